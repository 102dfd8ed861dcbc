"""Datasets from any source: a file, a folder, a TOML dataset card, or a registered name.

A :class:`Dataset` is a JSON-able description (absolute file paths plus the
options to read them), so a job can carry it to a worker process and rebuild
the same split there (:meth:`Dataset.to_dict`, :meth:`Dataset.from_dict`).
:func:`open_dataset` turns any source into one:

* a registered name (:func:`register_dataset`, or the entry-point group
  ``traj_toolkit.datasets``);
* a ``.toml`` dataset card, or a folder holding ``dataset.toml``;
* a folder: every ``.txt``, ``.csv``, ``.ndjson``, ``.jsonl`` and ``.json``
  file in it (not in sub-folders), in name order; the dataset is named after
  the folder;
* one file: the dataset is named after its stem.

The built-in ETH/UCY scene names are not datasets of this kind: they keep
their own files and protocols (:mod:`toolkit.data.scenes`,
:mod:`toolkit.data.protocols`).

A dataset card::

    name = "campus"
    files = ["walk_a.csv", "walk_b.csv"]   # relative to the card; glob patterns allowed
    format = "csv"                         # auto, social-gan, csv, trajnet, sdd
    fps = 10                               # frames per second of the frame numbers
    dt = 0.4                               # window step (s), optional
    units = "cm"                           # m, cm, mm, px; or scale = metres per unit
    labels = ["Pedestrian"]                # sdd only

    [columns]                              # csv only: our name = the file's header name
    frame = "frame_id"
    agent_id = "track"

    [split]                                # optional: the "card" protocol
    train = ["walk_a.csv"]
    val = [{ file = "walk_b.csv", end = 60.0 }]
    test = [{ file = "walk_b.csv", start = 60.0 }]   # seconds; [start, end)
"""

from __future__ import annotations

import glob
import hashlib
import json
import logging
import math
import re
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from toolkit.data.formats import FORMATS
from toolkit.data.recordings import FRAME_DT, Recording, load_recording, position_scale
from toolkit.data.scenes import SCENES
from toolkit.errors import ConfigError, DataError, DataMissingError, RegistryError
from toolkit.names import check_name

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "CARD_KEYS",
    "DATASET_ENTRY_POINT_GROUP",
    "MEAN_DATASET",
    "RESERVED_DATASET_NAMES",
    "Dataset",
    "Part",
    "looks_like_path",
    "missing_path_error",
    "open_dataset",
    "read_card",
    "register_dataset",
    "registered_datasets",
    "unregister_dataset",
]

log = logging.getLogger(__name__)

#: Entry-point group through which installed packages declare datasets.
DATASET_ENTRY_POINT_GROUP = "traj_toolkit.datasets"

#: The dataset label of the leaderboard's rows that average over datasets ("mean over datasets").
MEAN_DATASET = "mean"
#: Names no user dataset may take: they label rows the toolkit makes itself.
RESERVED_DATASET_NAMES = (MEAN_DATASET,)

#: Keys a dataset card may hold.
CARD_KEYS = ("name", "description", "files", "format", "fps", "dt", "units", "scale", "columns", "labels", "split")

#: File name suffixes a folder dataset picks up.
DATA_SUFFIXES = (".txt", ".csv", ".ndjson", ".jsonl", ".json")

#: The parts a card's ``[split]`` table may name.
SPLIT_PARTS = ("train", "val", "test")


@dataclass(frozen=True)
class Part:
    """A file, or a time range ``[start, end)`` of it (seconds on the file's clock), in a card's split.

    Parameters
    ----------
    file : str
        Absolute path.
    start, end : float, optional
        ``None``: from the beginning / to the end.
    """

    file: str
    start: float | None = None
    end: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        return {"file": self.file, "start": self.start, "end": self.end}


@dataclass(frozen=True)
class Dataset:
    """Recordings of one place or study, and how to read them (JSON-able).

    Parameters
    ----------
    name : str
        Stable name (card ``name``, folder name or file stem); rows of results carry it.
    files : tuple of str
        Absolute paths, in order.
    format : str
        ``auto`` or one of :data:`toolkit.data.formats.FORMATS`.
    fps : float, optional
        Frames per second of the frame numbers (see :func:`toolkit.data.recordings.load_recording`).
    dt : float, optional
        Window step (s) the dataset asks for; ``None``: the caller's (default 0.4).
    units : str, optional
    scale : float, optional
        Position units or metres per unit.
    columns : dict
        CSV column mapping (our name to the file's).
    labels : tuple of str, optional
        Stanford Drone classes to keep.
    split : dict, optional
        ``train`` / ``val`` / ``test`` to tuples of :class:`Part` (the ``card`` protocol).
    source : str
        Where the description came from (a card, folder or file path, or ``registered``).
    """

    name: str
    files: tuple[str, ...]
    format: str = "auto"
    fps: float | None = None
    dt: float | None = None
    units: str | None = None
    scale: float | None = None
    columns: dict[str, str] = field(default_factory=dict)
    labels: tuple[str, ...] | None = None
    split: dict[str, tuple[Part, ...]] | None = None
    source: str = ""

    def __post_init__(self) -> None:
        where = self.source or self.name
        if not self.name or not str(self.name).strip():
            raise ConfigError(f"{where}: a dataset needs a name")
        if not self.files:
            raise ConfigError(f"{where}: dataset {self.name!r} has no files")
        if self.format != "auto" and self.format not in FORMATS:
            raise ConfigError(f"{where}: unknown format {self.format!r}; known: auto, {', '.join(FORMATS)}")
        if self.format != "sdd" or self.units is not None or self.scale is not None:
            position_scale(self.units, self.scale, where=where)
        key = _key(str(self.name))
        if key in RESERVED_DATASET_NAMES:
            raise ConfigError(f"{where}: dataset name {self.name!r} is reserved (the leaderboard's row of the mean "
                              "over datasets); choose another")
        if key in _builtin_names():
            raise ConfigError(f"{where}: dataset name {self.name!r} is a built-in scene's; choose another, so that "
                              "its rows are not taken for the scene's")
        for key in ("fps", "dt"):
            value = getattr(self, key)
            if value is not None and not (isinstance(value, (int, float)) and not isinstance(value, bool)
                                          and math.isfinite(value) and value > 0):
                raise ConfigError(f"{where}: {key} must be a positive finite number, got {value!r}")
        stems = [Path(f).stem for f in self.files]
        dup = sorted({s for s in stems if stems.count(s) > 1})
        if dup:
            raise ConfigError(f"{where}: dataset {self.name!r} has two files named {dup[0]!r}; rename one")

    # ------------------------------------------------------------ reading
    def recording_name(self, file: str) -> str:
        """Name of a file's recording (its stem; agents are ``"<stem>:<id>"``)."""
        return Path(file).stem

    def load(self, file: str, *, dt: float | None = None) -> Recording:
        """Read one of the dataset's files on the window clock ``dt`` (default: the dataset's, else 0.4 s).

        Raises
        ------
        DataMissingError, DataError, ConfigError
        """
        step = dt if dt is not None else (self.dt if self.dt is not None else FRAME_DT)
        return load_recording(
            file, dt=step, format=self.format, fps=self.fps, columns=self.columns or None,
            units=self.units, scale=self.scale, labels=self.labels, name=self.recording_name(file), check_rate=True,
        )

    def find_file(self, key: str) -> str:
        """The file named ``key`` (a path, file name or stem).

        Raises
        ------
        ConfigError
            No file matches; the message lists the stems.
        """
        for f in self.files:
            if key in (f, Path(f).name, Path(f).stem):
                return f
        raise ConfigError(
            f"dataset {self.name!r} has no file {key!r}; files: {', '.join(Path(f).stem for f in self.files)}"
        )

    # ------------------------------------------------------------ JSON
    def to_dict(self) -> dict[str, Any]:
        """A JSON-able description from which :meth:`from_dict` rebuilds the same dataset."""
        return {
            "name": self.name,
            "files": list(self.files),
            "format": self.format,
            "fps": self.fps,
            "dt": self.dt,
            "units": self.units,
            "scale": self.scale,
            "columns": dict(self.columns),
            "labels": None if self.labels is None else list(self.labels),
            "split": None if self.split is None else {k: [p.to_dict() for p in v] for k, v in self.split.items()},
            "source": self.source,
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Dataset:
        """Rebuild a dataset from :meth:`to_dict`.

        Raises
        ------
        ConfigError
            Unknown keys or bad values.
        """
        known = {"name", "files", "format", "fps", "dt", "units", "scale", "columns", "labels", "split", "source"}
        extra = sorted(set(d) - known)
        if extra:
            raise ConfigError(f"dataset description has unknown key(s) {', '.join(extra)}")
        if "name" not in d or "files" not in d:
            raise ConfigError("dataset description needs 'name' and 'files'")
        split = d.get("split")
        return Dataset(
            name=str(d["name"]),
            files=tuple(str(f) for f in d["files"]),
            format=d.get("format") or "auto",
            fps=d.get("fps"),
            dt=d.get("dt"),
            units=d.get("units"),
            scale=d.get("scale"),
            columns=dict(d.get("columns") or {}),
            labels=None if d.get("labels") is None else tuple(d["labels"]),
            split=None if split is None else {k: tuple(Part(**p) for p in v) for k, v in split.items()},
            source=str(d.get("source", "")),
        )

    def fingerprint(self) -> str:
        """A short hash of the reading options and every file's name and contents (for job keys)."""
        h = hashlib.sha256()
        d = self.to_dict()
        d.pop("source")
        d["files"] = [Path(f).name for f in self.files]
        if d["split"]:
            d["split"] = {k: [dict(p, file=Path(p["file"]).name) for p in v] for k, v in d["split"].items()}
        h.update(json.dumps(d, sort_keys=True).encode())
        for f in self.files:
            try:
                h.update(Path(f).read_bytes())
            except OSError as exc:
                raise DataMissingError(f"{f}: cannot read data file of dataset {self.name!r}: {exc.strerror}") from None
        return h.hexdigest()[:16]


# ------------------------------------------------------------------ cards
def _toml_error(path: Path, exc: Exception) -> DataError:
    msg = str(exc)
    m = re.search(r"\(at line (\d+), column (\d+)\)", msg)
    if m:
        return DataError(f"{path}:{m.group(1)}: not valid TOML: {msg[: m.start()].strip()}")
    return DataError(f"{path}: not valid TOML: {msg}")


def _number_or_none(card: Path, key: str, value: Any) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{card}: {key} must be a number, got {value!r}")
    if key.startswith("split.") and not math.isfinite(value):  # TOML has nan and inf (fps, dt, scale: checked later)
        raise ConfigError(f"{card}: {key} must be a finite number, got {value!r} (leave it out for an open range)")
    return float(value)


def _card_files(card: Path, patterns: Any) -> tuple[str, ...]:
    if isinstance(patterns, str):
        patterns = [patterns]
    if not isinstance(patterns, list) or not patterns or not all(isinstance(p, str) for p in patterns):
        raise ConfigError(f"{card}: files must be a non-empty list of file names or glob patterns")
    out: list[str] = []
    for pattern in patterns:
        full = card.parent / pattern
        matches = sorted(glob.glob(str(full))) if glob.has_magic(pattern) else [str(full)]
        matches = [m for m in matches if Path(m).is_file()]
        if not matches:
            raise DataMissingError(f"{card}: files entry {pattern!r} matches no file in {card.parent}")
        out.extend(str(Path(m).resolve()) for m in matches if str(Path(m).resolve()) not in out)
    return tuple(out)


def _card_split(card: Path, table: Any, files: tuple[str, ...]) -> dict[str, tuple[Part, ...]]:
    if not isinstance(table, dict):
        raise ConfigError(f"{card}: [split] must be a table with train, val and test")
    extra = sorted(set(table) - set(SPLIT_PARTS))
    if extra:
        raise ConfigError(f"{card}: unknown split part(s) {', '.join(extra)}; known: {', '.join(SPLIT_PARTS)}")
    for need in ("train", "test"):
        if need not in table:
            raise ConfigError(f"{card}: [split] needs {need}")
    by_name: dict[str, str] = {}
    for f in files:
        for key in (f, Path(f).name, Path(f).stem):
            by_name[key] = f
        try:
            by_name[str(Path(f).relative_to(card.parent))] = f
        except ValueError:
            pass
    out: dict[str, tuple[Part, ...]] = {}
    for part in SPLIT_PARTS:
        entries = table.get(part, [])
        if isinstance(entries, (str, dict)):
            entries = [entries]
        parts = []
        for e in entries:
            if isinstance(e, str):
                e = {"file": e}
            if not isinstance(e, dict) or "file" not in e or not set(e) <= {"file", "start", "end"}:
                raise ConfigError(f"{card}: split.{part} entries are file names or {{file, start, end}} tables")
            if e["file"] not in by_name:
                raise ConfigError(f"{card}: split.{part} names {e['file']!r}, which is not among the files")
            start = _number_or_none(card, f"split.{part} start", e.get("start"))
            end = _number_or_none(card, f"split.{part} end", e.get("end"))
            if start is not None and end is not None and not end > start:
                raise ConfigError(
                    f"{card}: split.{part} range of {e['file']!r} is empty (end {end:g} <= start {start:g})"
                )
            parts.append(Part(by_name[e["file"]], start, end))
        out[part] = tuple(parts)
    return out


def read_card(path: str | Path) -> Dataset:
    """Read a TOML dataset card (see the module docstring for the keys).

    Raises
    ------
    DataMissingError
        The card or a file it names does not exist.
    DataError
        The card is not valid TOML (names file and line).
    ConfigError
        Unknown keys or values of the wrong kind (names the card).
    """
    card = Path(path).expanduser().resolve()
    try:
        raw = card.read_bytes()
    except OSError:
        raise DataMissingError(f"{card}: no such dataset card") from None
    try:
        data = tomllib.loads(raw.decode("utf-8-sig"))
    except UnicodeDecodeError:
        raise DataError(f"{card}: the dataset card is not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise _toml_error(card, exc) from None
    extra = sorted(set(data) - set(CARD_KEYS))
    if extra:
        raise ConfigError(f"{card}: unknown key(s) {', '.join(repr(k) for k in extra)}; known: {', '.join(CARD_KEYS)}")
    if "files" not in data:
        raise ConfigError(f"{card}: a dataset card needs files = [...]")
    name = data.get("name", card.parent.name if card.name == "dataset.toml" else card.stem)
    if not isinstance(name, str):
        raise ConfigError(f"{card}: name must be a string")
    if "name" in data:  # a name the card gives (one taken from a file name is shown escaped instead)
        check_name(f"{card}: dataset name", name)
    files = _card_files(card, data["files"])
    columns = data.get("columns", {})
    if not isinstance(columns, dict) or not all(isinstance(v, str) for v in columns.values()):
        raise ConfigError(f"{card}: [columns] maps our column names to the file's header names (strings)")
    labels = data.get("labels")
    if labels is not None:
        if isinstance(labels, str):
            labels = [labels]
        if not isinstance(labels, list) or not all(isinstance(x, str) for x in labels):
            raise ConfigError(f"{card}: labels must be a list of class names")
    for key in ("format", "units"):
        if key in data and not isinstance(data[key], str):
            raise ConfigError(f"{card}: {key} must be a string")
    return Dataset(
        name=name,
        files=files,
        format=data.get("format", "auto"),
        fps=_number_or_none(card, "fps", data.get("fps")),
        dt=_number_or_none(card, "dt", data.get("dt")),
        units=data.get("units"),
        scale=_number_or_none(card, "scale", data.get("scale")),
        columns=dict(columns),
        labels=None if labels is None else tuple(labels),
        split=None if "split" not in data else _card_split(card, data["split"], files),
        source=str(card),
    )


# ------------------------------------------------------------------ registry
_REGISTRY: dict[str, Dataset] = {}
_ENTRY_POINTS_LOADED = False


def _key(name: str) -> str:
    return name.strip().lower()


def _builtin_names() -> tuple[str, ...]:
    return tuple(SCENES)


def register_dataset(name: str, source: Any, **options: Any) -> Dataset:
    """Register a dataset under a name, so that it can be used like a built-in scene.

    Parameters
    ----------
    name : str
    source : Dataset, dict, str or Path
        Anything :func:`open_dataset` takes (a card, folder, file, or description).
    **options
        Overrides of the dataset's fields (``fps``, ``dt``, ``format``, ``units``, ``scale``, ...).

    Returns
    -------
    Dataset
        Named ``name``.

    Raises
    ------
    RegistryError
        The name is a built-in scene or already registered.
    """
    key = _key(name)
    if not key:
        raise RegistryError("a dataset name must not be empty")
    check_name("dataset name", name, error=RegistryError)
    if key in _builtin_names():
        raise RegistryError(f"dataset name {name!r} is a built-in scene")
    if key in _REGISTRY:
        raise RegistryError(f"dataset {name!r} is already registered (from {_REGISTRY[key].source or 'Python'})")
    ds = replace(open_dataset(source, **options), name=name.strip())
    _REGISTRY[key] = ds
    return ds


def unregister_dataset(name: str) -> None:
    """Remove a registered dataset (no error when absent)."""
    _REGISTRY.pop(_key(name), None)


def _load_entry_points() -> None:
    global _ENTRY_POINTS_LOADED
    if _ENTRY_POINTS_LOADED:
        return
    _ENTRY_POINTS_LOADED = True
    from importlib.metadata import entry_points

    for ep in entry_points(group=DATASET_ENTRY_POINT_GROUP):
        if _key(ep.name) in _REGISTRY:
            continue
        try:
            obj = ep.load()
            if callable(obj) and not isinstance(obj, (Dataset, str, Path, dict)):
                obj = obj()
            register_dataset(ep.name, obj)
        except Exception as exc:  # noqa: BLE001 - an installed plug-in may raise anything
            reason = " ".join(str(exc).split()) or type(exc).__name__
            raise RegistryError(
                f"dataset entry point {ep.name!r} ({ep.value}) of group {DATASET_ENTRY_POINT_GROUP} failed: {reason}"
            ) from None


def registered_datasets() -> dict[str, Dataset]:
    """Every registered dataset by name (entry points loaded on the first call)."""
    _load_entry_points()
    return {ds.name: ds for ds in _REGISTRY.values()}


# ------------------------------------------------------------------ opening
def looks_like_path(text: str) -> bool:
    """Whether a dataset given as text is meant as a path: it holds a path separator, starts with ``~`` or ``.``,
    or ends in a data file's or a card's suffix (``.csv``, ``.txt``, ``.toml``, ...)."""
    text = str(text).strip()
    return bool(text) and ("/" in text or "\\" in text or text.startswith(("~", "."))
                           or Path(text).suffix.lower() in (*DATA_SUFFIXES, ".toml"))


def missing_path_error(text: str) -> ConfigError:
    """The one-line error of a dataset path that does not exist: ``file not found: PATH``."""
    return ConfigError(f"file not found: {Path(str(text).strip()).expanduser()}")


def _folder(path: Path) -> Dataset:
    card = path / "dataset.toml"
    if card.is_file():
        return read_card(card)
    files = sorted(
        str(p.resolve()) for p in path.iterdir()
        if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in DATA_SUFFIXES
    )
    if not files:
        raise DataMissingError(f"{path}: the folder holds no data file ({', '.join(DATA_SUFFIXES)})")
    return Dataset(name=path.resolve().name, files=tuple(files), source=str(path.resolve()))


def open_dataset(source: Any, **options: Any) -> Dataset:
    """A :class:`Dataset` from a registered name, a card, a folder, a file, a description or a Dataset.

    Parameters
    ----------
    source : Dataset, dict, str or Path
        See the module docstring.
    **options
        Overrides of the dataset's fields; ``None`` values are ignored.

    Raises
    ------
    ConfigError
        An unknown name that is no path either ("unknown dataset ..."), a path that does not exist
        ("file not found: PATH"), or bad options.
    DataMissingError, DataError
        A card, folder or file that cannot be read.
    """
    if isinstance(source, Dataset):
        ds = source
    elif isinstance(source, dict):
        ds = Dataset.from_dict(source)
    elif isinstance(source, (str, Path)):
        text = str(source).strip()
        registered = registered_datasets() if text else {}
        by_key = {_key(k): v for k, v in registered.items()}
        path = Path(text).expanduser()
        if text and _key(text) in by_key:
            ds = by_key[_key(text)]
        elif _key(text) in _builtin_names():
            raise ConfigError(
                f"{text!r} is a built-in scene, not a dataset of files: its splits come from make_split({text!r}, ...)"
            )
        elif text and path.is_dir():
            ds = _folder(path)
        elif text and path.is_file() and path.suffix.lower() == ".toml":
            ds = read_card(path)
        elif text and path.is_file():
            resolved = path.resolve()
            ds = Dataset(name=resolved.stem, files=(str(resolved),), source=str(resolved))
        elif looks_like_path(text):
            raise missing_path_error(text)
        else:
            known = ", ".join([*_builtin_names(), *registered])
            raise ConfigError(
                f"unknown dataset {str(source)!r}: not a built-in scene or registered dataset ({known}), "
                f"and no such file, folder or card"
            )
    else:
        raise ConfigError(f"a dataset is a name, a path, a description or a Dataset, not {type(source).__name__}")
    overrides = {k: v for k, v in options.items() if v is not None}
    if overrides:
        unknown = sorted(set(overrides) - set(Dataset.__dataclass_fields__))
        if unknown:
            raise ConfigError(f"unknown dataset option(s) {', '.join(unknown)}")
        ds = replace(ds, **overrides)
    return ds
