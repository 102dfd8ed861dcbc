"""Named ETH/UCY scenes, where their files live, and how to fetch them.

The data directory is found in this order: an explicit ``data_dir`` (the
``--data-dir`` option), the environment variable ``TRAJ_DATA_DIR``, the
per-user cache directory (see :func:`default_data_dir`; ``data download``
fills it), then the copy embedded in the package (``eth_ucy.tar.xz``, unpacked
once into its own folder of the user cache, see :func:`embedded_data_dir`).
:func:`locate_data` says which one is in use. A data directory holds the
Social-GAN layout: ``all_data/``, ``train/`` and ``val/``.
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from toolkit.errors import ConfigError, DataError, DataMissingError, did_you_mean

__all__ = [
    "SCENES",
    "SceneFiles",
    "scene_files",
    "resolve_data_dir",
    "DataLocation",
    "locate_data",
    "default_data_dir",
    "embedded_archive",
    "embedded_data_dir",
    "DATA_ENV_VAR",
    "FILE_CHECKSUMS",
    "FILE_SIZES",
    "download_data",
    "DOWNLOAD_URLS",
    "DOWNLOAD_SOURCE_PATHS",
    "verify_data",
]

log = logging.getLogger(__name__)

DATA_ENV_VAR = "TRAJ_DATA_DIR"


@dataclass(frozen=True)
class SceneFiles:
    """The files of one named scene.

    Parameters
    ----------
    name : str
    test_files : tuple of str
        File stems tested on (e.g. ``("students001", "students003")``).
    extra_train_files : tuple of str
        Train-only file stems recorded at the same place (never tested on).
    """

    name: str
    test_files: tuple[str, ...]
    extra_train_files: tuple[str, ...] = ()

    @property
    def all_files(self) -> tuple[str, ...]:
        """Every file stem of the scene."""
        return self.test_files + self.extra_train_files


#: The five ETH/UCY scenes.
SCENES: dict[str, SceneFiles] = {
    "eth": SceneFiles("eth", ("biwi_eth",)),
    "hotel": SceneFiles("hotel", ("biwi_hotel",)),
    "univ": SceneFiles("univ", ("students001", "students003"), ("uni_examples",)),
    "zara1": SceneFiles("zara1", ("crowds_zara01",)),
    "zara2": SceneFiles("zara2", ("crowds_zara02",), ("crowds_zara03",)),
}

#: SHA-256 of every file of the public copies, by relative path.
FILE_CHECKSUMS: dict[str, str] = {
    "all_data/biwi_eth.txt": "cf8d3fd342a15f409ebc2a1fc76b91a0f06390bd21f1e11410f3859331ab082b",
    "all_data/biwi_hotel.txt": "9caa771bb9153d6b809dd0916b6f86761b641e6bbb15e766c1de3133fbbb7fcf",
    "all_data/crowds_zara01.txt": "1147a1962a09abfb86f28c6cddcac862e095a0cf129b3016385b69eacdd09d85",
    "all_data/crowds_zara02.txt": "8a649d0f8c9ae75c87c4d23a85f892786b0aa30266e996c7be03e69dafff22ff",
    "all_data/crowds_zara03.txt": "16b3e899932c4baacd07f45013d5b921f90bc5a29eb2b0fe42f4d7c904ac3108",
    "all_data/students001.txt": "a6d87f278d94136fe39b8be91555487a29ac77259ae403b9dba2d5c18caf7b5b",
    "all_data/students003.txt": "e25798b660634330aa89f8bb259425de720e84d0873902726c1d1f4ccff21d6c",
    "all_data/uni_examples.txt": "61f432c0ab3070ed0ef150fbeabcd7baf839cab5495a46e6105bd747f0a092a7",
    "train/biwi_eth_train.txt": "7905d1337f8466c3ebcd80e8264158209370e939774a371d215491256128407e",
    "train/biwi_hotel_train.txt": "f3f485043273e3d972efd73770df0021ec7d3d5135f60d2e2ca5809f68d6f104",
    "train/crowds_zara01_train.txt": "5b2ff1a334f4b3e8595e0ee898874b1795561db7bde97e90cbc4a1382c8c3d56",
    "train/crowds_zara02_train.txt": "9fd606341135d7d211c3af259c9eb2c25e4c7035efc43d3007ceeef6f954b247",
    "train/crowds_zara03_train.txt": "d38a0a6cd1e24adadbb3b15cac97b747e5c6ace2c59d457d805f38a4d91d5a03",
    "train/students001_train.txt": "f41a0a63301e1c15104205c4a1540db477ddc3330ee2801a976d7b9fc238a63e",
    "train/students003_train.txt": "85fe6324e9a0b94acb21617eb0331f543fe5ebf0caee1e253794bca554f35daf",
    "train/uni_examples_train.txt": "06866bea5c2f589094473371e9fb6b653c7af95e5f748434bc1024544c5e1c7a",
    "val/biwi_eth_val.txt": "ed19f8ee52e024788658d70060c1452b991aa506b78ea649c74f79e075ad20b9",
    "val/biwi_hotel_val.txt": "5c6026c5c6feb81295187e2e063d86197344428811ac2ae98a45bdfb5dfa79ed",
    "val/crowds_zara01_val.txt": "d5212e4e3289aa44365e5ce34a476ef2a4208c89bd6a29204ece097c7f33c157",
    "val/crowds_zara02_val.txt": "361949e5655814680e1185bdd23344932f7b6ccc0d7120c34b523495d0fc69f8",
    "val/crowds_zara03_val.txt": "60d464e21fd3851fab146ec3b35d0db4155b3c057f4b46050336eac59314f0f5",
    "val/students001_val.txt": "dc8f3147820e80642903041b017292eb03ea5df81ffd2974b47a725d8ffeb394",
    "val/students003_val.txt": "b7aa6dcedba0e9036272dc363e2a25e6bb80d7485d75dcb3fff918ce01b10e24",
    "val/uni_examples_val.txt": "436dfa865ffab37957e928e227a1b6cc836ab0e6b7652abbf5d06cdf5638dee4",
}

#: Size in bytes of every file of :data:`FILE_CHECKSUMS`; a download is cut off beyond it.
FILE_SIZES: dict[str, int] = {
    "all_data/biwi_eth.txt": 116970,
    "all_data/biwi_hotel.txt": 143799,
    "all_data/crowds_zara01.txt": 205711,
    "all_data/crowds_zara02.txt": 392227,
    "all_data/crowds_zara03.txt": 199834,
    "all_data/students001.txt": 879714,
    "all_data/students003.txt": 724279,
    "all_data/uni_examples.txt": 109307,
    "train/biwi_eth_train.txt": 83681,
    "train/biwi_hotel_train.txt": 117490,
    "train/crowds_zara01_train.txt": 171116,
    "train/crowds_zara02_train.txt": 306018,
    "train/crowds_zara03_train.txt": 146945,
    "train/students001_train.txt": 738442,
    "train/students003_train.txt": 629898,
    "train/uni_examples_train.txt": 89740,
    "val/biwi_eth_val.txt": 44273,
    "val/biwi_hotel_val.txt": 39395,
    "val/crowds_zara01_val.txt": 34595,
    "val/crowds_zara02_val.txt": 86209,
    "val/crowds_zara03_val.txt": 52889,
    "val/students001_val.txt": 141272,
    "val/students003_val.txt": 94381,
    "val/uni_examples_val.txt": 19567,
}

#: The public repository the files are fetched from, pinned to one commit.
DOWNLOAD_REPOSITORY = "StanfordASL/Trajectron-plus-plus"
DOWNLOAD_COMMIT = "40dec06e9cfef9e0d5f5ec69da2c4058a556bba9"
_DOWNLOAD_ROOT = (
    f"https://raw.githubusercontent.com/{DOWNLOAD_REPOSITORY}/{DOWNLOAD_COMMIT}/experiments/pedestrians/raw/"
)

#: Path inside the download repository (below ``experiments/pedestrians/raw/``) of each
#: file, by relative path of the data directory. The repository keeps the Social-GAN
#: layout ``<scene>/{train,val,test}/<file>`` plus a ``raw/all_data`` folder with the
#: train-only recordings (``crowds_zara03``, ``uni_examples``) whole.
DOWNLOAD_SOURCE_PATHS: dict[str, str] = {
    "all_data/biwi_eth.txt": "eth/test/biwi_eth.txt",
    "all_data/biwi_hotel.txt": "hotel/test/biwi_hotel.txt",
    "all_data/crowds_zara01.txt": "zara1/test/crowds_zara01.txt",
    "all_data/crowds_zara02.txt": "zara2/test/crowds_zara02.txt",
    "all_data/crowds_zara03.txt": "raw/all_data/crowds_zara03.txt",
    "all_data/students001.txt": "univ/test/students001.txt",
    "all_data/students003.txt": "univ/test/students003.txt",
    "all_data/uni_examples.txt": "raw/all_data/uni_examples.txt",
    "train/biwi_eth_train.txt": "hotel/train/biwi_eth_train.txt",
    "train/biwi_hotel_train.txt": "eth/train/biwi_hotel_train.txt",
    "train/crowds_zara01_train.txt": "eth/train/crowds_zara01_train.txt",
    "train/crowds_zara02_train.txt": "eth/train/crowds_zara02_train.txt",
    "train/crowds_zara03_train.txt": "eth/train/crowds_zara03_train.txt",
    "train/students001_train.txt": "eth/train/students001_train.txt",
    "train/students003_train.txt": "eth/train/students003_train.txt",
    "train/uni_examples_train.txt": "eth/train/uni_examples_train.txt",
    "val/biwi_eth_val.txt": "raw/val/biwi_eth_val.txt",
    "val/biwi_hotel_val.txt": "zara1/val/biwi_hotel_val.txt",
    "val/crowds_zara01_val.txt": "hotel/val/crowds_zara01_val.txt",
    "val/crowds_zara02_val.txt": "raw/val/crowds_zara02_val.txt",
    "val/crowds_zara03_val.txt": "zara1/val/crowds_zara03_val.txt",
    "val/students001_val.txt": "hotel/val/students001_val.txt",
    "val/students003_val.txt": "eth/val/students003_val.txt",
    "val/uni_examples_val.txt": "eth/val/uni_examples_val.txt",
}

#: Download URL of every file of :data:`FILE_CHECKSUMS`, by relative path.
DOWNLOAD_URLS: dict[str, str] = {rel: _DOWNLOAD_ROOT + src for rel, src in DOWNLOAD_SOURCE_PATHS.items()}

#: Bytes read per call while downloading.
_DOWNLOAD_CHUNK = 1 << 16

#: Environment variable naming a mirror: a URL template with the field ``{path}``
#: (a key of FILE_CHECKSUMS), e.g. ``file:///srv/eth_ucy/{path}``; it replaces
#: :data:`DOWNLOAD_URLS` when set. The fields ``{scene}``, ``{split}`` (``train``,
#: ``val`` or ``test``) and ``{file}`` serve mirrors in the Social-GAN layout.
DOWNLOAD_URL_ENV_VAR = "TRAJ_DATA_URL"

#: What a failed download tells the user to do next.
_NEXT_STEP = (f"run the command again when online (files already verified are kept), point ${DOWNLOAD_URL_ENV_VAR} "
              "at a mirror (a URL with {path}), or copy a Social-GAN ETH/UCY directory there yourself and check it "
              "with 'data info'")

#: A mirror template used instead of :data:`DOWNLOAD_URLS` (``None``: use the table).
DOWNLOAD_URL_TEMPLATE: str | None = None


def scene_files(name: str) -> SceneFiles:
    """The :class:`SceneFiles` of a named scene.

    Raises
    ------
    ConfigError
        For an unknown name; the message lists the known ones.
    """
    key = name.strip().lower()
    if key not in SCENES:
        raise ConfigError(f"unknown dataset {name!r}{did_you_mean(key, SCENES)}; known: {', '.join(SCENES)}")
    return SCENES[key]


def user_cache_root() -> Path:
    """The toolkit's per-user cache folder (``platformdirs`` user cache, e.g. ``~/.cache/traj-toolkit``)."""
    import platformdirs

    return Path(platformdirs.user_cache_dir("traj-toolkit"))


def default_data_dir() -> Path:
    """The per-user cache directory for the data (``<user cache>/eth_ucy``), where ``data download`` writes."""
    return user_cache_root() / "eth_ucy"


#: File name of the ETH/UCY archive shipped as package data of ``toolkit.data``.
EMBEDDED_ARCHIVE = "eth_ucy.tar.xz"


def embedded_archive() -> Path | None:
    """Path of the ETH/UCY archive shipped with the package, or ``None`` when the install lacks it."""
    from importlib.resources import files

    path = Path(str(files("toolkit.data") / EMBEDDED_ARCHIVE))
    return path if path.is_file() else None


def embedded_data_dir(archive: str | Path | None = None) -> Path:
    """The embedded ETH/UCY copy as a data directory, unpacked on first use.

    The archive is unpacked once into ``<user cache>/eth_ucy-embedded-<sha>``
    (``<sha>``: the first 12 hex digits of the archive's SHA-256, so a new
    archive never mixes with an old copy), atomically and only after every
    file matched :data:`FILE_CHECKSUMS` (see
    :func:`toolkit.data.embedded.unpack_archive`). It is kept apart from
    ``<user cache>/eth_ucy`` so that downloaded and embedded copies stay
    distinguishable.

    Parameters
    ----------
    archive : str or Path, optional
        Defaults to the archive shipped with the package.

    Raises
    ------
    DataMissingError
        The install carries no archive.
    DataError
        The archive is damaged or truncated, or cannot be unpacked; one line.
    """
    from toolkit.data.embedded import archive_digest, unpack_archive

    path = embedded_archive() if archive is None else Path(archive)
    if path is None or not path.is_file():
        raise DataMissingError(
            f"this install carries no embedded ETH/UCY archive ({EMBEDDED_ARCHIVE}): pass --data-dir DIR, "
            f"set {DATA_ENV_VAR}=DIR, or run 'python cli.py data download'"
        )
    target = user_cache_root() / f"eth_ucy-embedded-{archive_digest(path)[:12]}"
    return unpack_archive(path, target, FILE_CHECKSUMS)


@dataclass(frozen=True)
class DataLocation:
    """Where the ETH/UCY data in use lies, and which copy it is.

    Parameters
    ----------
    path : Path
        The data directory.
    source : str
        ``"--data-dir"``, ``"$TRAJ_DATA_DIR"``, ``"user cache"`` or ``"embedded"``.
    detail : str
        One line for people, e.g. ``"embedded copy (eth_ucy.tar.xz in the package)"``.
    """

    path: Path
    source: str
    detail: str


def locate_data(data_dir: str | Path | None = None) -> DataLocation:
    """Find the data directory in use and say which copy it is.

    Order: ``data_dir`` (``--data-dir``), ``$TRAJ_DATA_DIR``, the user cache
    (when it holds ``all_data/``), then the embedded copy. An explicit
    directory or variable that holds no data is an error, never skipped.

    Raises
    ------
    DataMissingError
        One line naming where it looked and how to fix it.
    DataError
        The embedded archive is damaged.
    """
    fix = f"pass --data-dir DIR, set {DATA_ENV_VAR}=DIR, or run 'python cli.py data download'"
    for value, source in ((data_dir, "--data-dir"), (os.environ.get(DATA_ENV_VAR), f"${DATA_ENV_VAR}")):
        if value is not None and str(value) != "":
            path = Path(value).expanduser()
            if not (path / "all_data").is_dir():
                raise DataMissingError(f"no ETH/UCY data in {path} (from {source}): {fix}")
            return DataLocation(path, source, f"{path} (from {source})")
    cache = default_data_dir()
    if (cache / "all_data").is_dir():
        return DataLocation(cache, "user cache", f"{cache} (the user cache; 'data download' refreshes it)")
    archive = embedded_archive()
    if archive is None:
        raise DataMissingError(f"no ETH/UCY data in {cache} (the user cache) and no embedded copy: {fix}")
    path = embedded_data_dir(archive)
    return DataLocation(path, "embedded", f"{path} (the embedded copy, unpacked from {archive})")


def resolve_data_dir(data_dir: str | Path | None = None, *, must_exist: bool = True) -> Path:
    """Find the data directory: the argument, ``$TRAJ_DATA_DIR``, the user cache, then the embedded copy.

    Parameters
    ----------
    data_dir : str or Path, optional
    must_exist : bool
        When true, see :func:`locate_data`. When false, the directory to
        write into (``data download``): the argument, else
        ``$TRAJ_DATA_DIR``, else the user cache, whether or not it holds data
        (the embedded copy is never a target).

    Raises
    ------
    DataMissingError
        One line naming where it looked and how to fix it.
    """
    if must_exist:
        return locate_data(data_dir).path
    if data_dir is not None and str(data_dir) != "":
        return Path(data_dir).expanduser()
    if os.environ.get(DATA_ENV_VAR):
        return Path(os.environ[DATA_ENV_VAR]).expanduser()
    return default_data_dir()


def file_path(data_dir: Path, part: str, stem: str) -> Path:
    """Path of a scene file: ``part`` is ``all_data``, ``train`` or ``val``.

    Raises
    ------
    DataMissingError
        When the file is absent.
    """
    name = f"{stem}.txt" if part == "all_data" else f"{stem}_{part}.txt"
    path = data_dir / part / name
    if not path.is_file():
        raise DataMissingError(
            f"missing data file {path}: the data directory is incomplete; "
            f"run 'python cli.py data download' or point --data-dir at a full copy"
        )
    return path


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def verify_data(data_dir: str | Path) -> dict[str, str]:
    """Check every file against :data:`FILE_CHECKSUMS`.

    Returns
    -------
    dict
        Relative path to ``"ok"``, ``"missing"`` or ``"checksum mismatch"``.
    """
    data_dir = Path(data_dir)
    out = {}
    for rel, digest in FILE_CHECKSUMS.items():
        p = data_dir / rel
        if not p.is_file():
            out[rel] = "missing"
        else:
            out[rel] = "ok" if _sha256(p) == digest else "checksum mismatch"
    return out


_SCENE_OF_FILE = {
    "biwi_eth": "eth",
    "biwi_hotel": "hotel",
    "crowds_zara01": "zara1",
    "crowds_zara02": "zara2",
    "crowds_zara03": "zara2",
    "students001": "univ",
    "students003": "univ",
    "uni_examples": "univ",
}


def _url_for(rel: str, template: str | None = None, urls: Mapping[str, str] | None = None) -> str:
    """The URL of one file: from a mirror ``template`` when given, else from the table.

    Parameters
    ----------
    rel : str
        A key of :data:`FILE_CHECKSUMS`, e.g. ``"train/biwi_eth_train.txt"``.
    template : str, optional
        With the fields ``{path}`` (``rel``), ``{scene}``, ``{split}`` and ``{file}``.
    urls : mapping, optional
        Relative path to URL; defaults to :data:`DOWNLOAD_URLS`.

    Raises
    ------
    ConfigError
        The table has no URL for ``rel``, or the template has an unknown field.
    """
    if template:
        part, name = rel.split("/", 1)
        stem = name[:-4]
        for suffix in ("_train", "_val"):
            if stem.endswith(suffix):
                stem = stem[: -len(suffix)]
        scene = _SCENE_OF_FILE.get(stem, "")
        split = {"all_data": "test", "train": "train", "val": "val"}.get(part, part)
        try:
            return template.format(scene=scene, split=split, file=name, path=rel)
        except (KeyError, IndexError, ValueError) as exc:
            raise ConfigError(f"bad download URL template {template!r}: {exc}") from None
    table = DOWNLOAD_URLS if urls is None else urls
    if rel not in table:
        raise ConfigError(f"no download URL for {rel}")
    return table[rel]


def download_data(
    data_dir: str | Path | None = None,
    *,
    url_template: str | None = None,
    urls: Mapping[str, str] | None = None,
    progress: bool = True,
    timeout: float = 30.0,
) -> Path:
    """Download the public copies into the data directory and verify their checksums.

    Files already present with the right checksum are kept (not fetched again).
    Each response is read in chunks and cut off past the file's known size
    (:data:`FILE_SIZES`). Each file is written atomically, and only after its SHA-256 matches
    :data:`FILE_CHECKSUMS`, so an interrupted or corrupt download leaves no
    partial or wrong file.

    Parameters
    ----------
    data_dir : str or Path, optional
        Target; defaults as in :func:`resolve_data_dir` (without requiring it to exist).
    url_template : str, optional
        A mirror: URL with the field ``{path}`` (or ``{scene}``, ``{split}``,
        ``{file}``); defaults to ``$TRAJ_DATA_URL``, then
        :data:`DOWNLOAD_URL_TEMPLATE`. ``file://`` URLs work too.
    urls : mapping, optional
        Relative path to URL, used when no template is given; defaults to
        :data:`DOWNLOAD_URLS` (the pinned public repository).
    progress : bool
        Show a progress bar.
    timeout : float
        Seconds per request.

    Returns
    -------
    Path
        The data directory.

    Raises
    ------
    DataError
        A file could not be fetched, is larger than its known size, or its
        checksum does not match; the message names the file.
    """
    import urllib.error
    import urllib.request

    from toolkit._io import atomic_write_bytes
    from toolkit.progress import progress_bar

    target = resolve_data_dir(data_dir, must_exist=False)
    template = url_template or os.environ.get(DOWNLOAD_URL_ENV_VAR) or DOWNLOAD_URL_TEMPLATE
    todo = [rel for rel, status in verify_data(target).items() if status != "ok"]
    log.info("%d of %d data files to fetch into %s", len(todo), len(FILE_CHECKSUMS), target)
    with progress_bar(total=len(todo), desc="download", unit="file", disable=not progress) as bar:
        for rel in todo:
            url = _url_for(rel, template, urls)
            limit = FILE_SIZES[rel]
            chunks: list[bytes] = []
            received = 0
            try:
                with urllib.request.urlopen(url, timeout=timeout) as resp:  # noqa: S310 - fixed https/file URLs
                    # read in chunks and never more than one byte past the known size, so a
                    # mirror serving an endless or huge body cannot exhaust memory
                    while received <= limit:
                        chunk = resp.read(min(_DOWNLOAD_CHUNK, limit + 1 - received))
                        if not chunk:
                            break
                        chunks.append(chunk)
                        received += len(chunk)
            except (urllib.error.URLError, OSError, ValueError) as exc:
                reason = getattr(exc, "reason", exc)
                raise DataError(f"could not fetch {rel} from {url}: {reason}; {_NEXT_STEP}") from None
            if received > limit:
                raise DataError(
                    f"{rel} from {url} is larger than its known size of {limit} bytes: download stopped "
                    f"(file not written); {_NEXT_STEP}"
                )
            data = b"".join(chunks)
            digest = hashlib.sha256(data).hexdigest()
            if digest != FILE_CHECKSUMS[rel]:
                raise DataError(
                    f"checksum mismatch for {rel} from {url}: got sha256 {digest[:16]}..., "
                    f"expected {FILE_CHECKSUMS[rel][:16]}... (file not written); {_NEXT_STEP}"
                )
            atomic_write_bytes(target / rel, data)
            bar.update(1)
    return target
