"""Jobs: the full configuration of one (dataset, protocol, predictor, configuration, seed) run, and its stable key.

Every job has a stable key: a hash of its full configuration, the toolkit
version and a fingerprint of the data files.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from toolkit._version import __version__
from toolkit.choices import DEFAULT_WINDOW_RULE
from toolkit.data.datasets import Dataset
from toolkit.names import file_part
from toolkit.plugin_code import code_identity

__all__ = [
    "JobSpec", "PredictionFileRef", "job_key", "data_fingerprint", "KEY_IGNORED_OVERRIDES", "SPEC_FIELDS_OUTSIDE_KEY",
]


@dataclass(frozen=True)
class PredictionFileRef:
    """The prediction file a job scores instead of running a predictor (forecasts computed elsewhere).

    Parameters
    ----------
    path : str
        Absolute path of the file.
    sha256 : str
        Digest of its bytes when the job was made
        (:func:`toolkit.predictors.prediction_files.file_sha256`); a file changed since fails the job.
    fingerprint : str
        Fingerprint of the split's test windows it was checked against
        (:func:`toolkit.data.exchange.split_fingerprint`).
    """

    path: str
    sha256: str
    fingerprint: str


@dataclass(frozen=True)
class JobSpec:
    """The full configuration of one job (JSON-able).

    Parameters
    ----------
    dataset, protocol, predictor : str
    seed : int
    obs_len, pred_len, stride : int
    quick : bool
    overrides : dict
        Hyper-parameters given to the predictor (those it accepts).
    plugins : tuple of str
        Modules or files to import first (they register the predictor).
    data_dir : str
        Absolute data directory (not part of the key; the data fingerprint is).
    tag : dict
        Extra labels copied into the row (e.g. a swept parameter); part of the key.
    group : str
        Jobs with the same group, dataset, protocol and seed run in one process
        (a shared trained model).
    source : dict, optional
        A dataset of one's own: its ``Dataset.to_dict()`` description, from
        which a worker rebuilds it (``dataset`` is then its name); the key
        holds its :meth:`~toolkit.data.datasets.Dataset.fingerprint` instead.
    dt : float, optional
        Window step (s); ``None``: the dataset card's, else 0.4.
    fps : float, optional
        Frames per second of a dataset of one's own.
    fold : str, optional
        ``loo`` on a dataset of one's own: the file tested on.
    window_counts : dict, optional
        Windows of the job's split per part (``train``, ``val``, ``test``),
        as counted when the grid was planned (the data is read then anyway);
        the runner orders jobs by the cost they imply
        (:mod:`toolkit.runs.schedule`). Not part of the key, like
        ``data_dir`` and ``group``.
    prediction_file : PredictionFileRef, optional
        The job scores this prediction file under the name ``predictor``
        (:class:`toolkit.predictors.prediction_files.PredictionFile`) instead of
        running a registered predictor.
    windows : str
        The window rule of ``loo`` (``sgan``, the default, ``trajectron`` or
        ``cvm``; :mod:`toolkit.data.protocols`).
    plugin_code : dict, optional
        The code each plug-in loads, plug-in to file to sha256
        (:func:`toolkit.plugin_code.plugin_code`), read when the grid was
        planned, so that every process computes the same key; a plug-in it
        does not hold (or ``None``) is read when the key is computed.

    ``source``, ``dt``, ``fps``, ``fold`` and ``prediction_file`` enter the
    key only when set, and ``windows`` only when it is not ``sgan``, so jobs
    that leave them out keep their keys (and their stored records);
    ``to_dict`` leaves ``prediction_file`` and ``plugin_code`` out when they
    are not set and ``windows`` when it is ``sgan``.
    """

    dataset: str
    protocol: str
    predictor: str
    seed: int = 0
    obs_len: int = 8
    pred_len: int = 12
    stride: int = 1
    quick: bool = False
    overrides: dict[str, Any] = field(default_factory=dict)
    plugins: tuple[str, ...] = ()
    data_dir: str = ""
    tag: dict[str, Any] = field(default_factory=dict)
    group: str = ""
    source: dict[str, Any] | None = None
    dt: float | None = None
    fps: float | None = None
    fold: str | None = None
    window_counts: dict[str, int] | None = None
    prediction_file: PredictionFileRef | None = None
    windows: str = DEFAULT_WINDOW_RULE
    plugin_code: dict[str, dict[str, str]] | None = None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["plugins"] = list(self.plugins)
        for optional in ("prediction_file", "plugin_code"):
            if d[optional] is None:
                d.pop(optional)
        if self.windows == DEFAULT_WINDOW_RULE:
            d.pop("windows")
        return d

    @staticmethod
    def from_dict(d: dict[str, Any]) -> JobSpec:
        d = dict(d)
        d["plugins"] = tuple(d.get("plugins", ()))
        if isinstance(d.get("prediction_file"), dict):
            d["prediction_file"] = PredictionFileRef(**d["prediction_file"])
        return JobSpec(**d)


_FINGERPRINTS: dict[str, str] = {}


def data_fingerprint(data_dir: str | Path) -> str:
    """A hash of every data file's relative path and contents (cached per directory)."""
    root = Path(data_dir)
    key = str(root.resolve())
    if key not in _FINGERPRINTS:
        h = hashlib.sha256()
        for p in sorted(root.glob("*/*")):
            if p.is_file() and not p.name.startswith(".") and not p.parent.name.startswith("."):
                h.update(str(p.relative_to(root)).encode())
                h.update(p.read_bytes())
        _FINGERPRINTS[key] = h.hexdigest()[:16]
    return _FINGERPRINTS[key]


#: Fields of a job's configuration that are not part of its key (where the data lies, how jobs are grouped
#: and ordered).
SPEC_FIELDS_OUTSIDE_KEY = ("data_dir", "group", "window_counts", "plugin_code")

#: Overrides that change where things are cached or computed, not what is computed (left out of job keys):
#: the model cache, forced retraining, and the networks' device.
KEY_IGNORED_OVERRIDES = frozenset({"cache_dir", "retrain", "device"})


def _plugin_identity(spec: str) -> str:
    """A plug-in by its file's name, or a module by its name (its code enters the key by digest)."""
    path = Path(spec)
    return path.name if spec.endswith(".py") and path.is_file() else spec


def job_key(spec: JobSpec) -> str:
    """The stable key of a job: configuration, toolkit version and data fingerprint (of a dataset of one's own: its).

    A job with plug-ins holds the digests of the code they load (the
    plug-in's file or module and its local imports,
    :mod:`toolkit.plugin_code`): an edit of any of them gives a new key.
    """
    d = spec.to_dict()
    for outside in SPEC_FIELDS_OUTSIDE_KEY:
        d.pop(outside, None)
    d["plugins"] = [_plugin_identity(p) for p in spec.plugins]
    if spec.plugins:
        d["plugin_code"] = code_identity(spec.plugins, spec.plugin_code)
    d["overrides"] = {k: v for k, v in spec.overrides.items() if k not in KEY_IGNORED_OVERRIDES}
    d["toolkit_version"] = __version__
    for optional in ("source", "dt", "fps", "fold"):
        if d[optional] is None:
            d.pop(optional)
    if spec.source is not None:
        d["source"] = Dataset.from_dict(spec.source).fingerprint()
        d["data"] = ""
    else:
        d["data"] = data_fingerprint(spec.data_dir) if spec.data_dir else ""
    text = json.dumps(d, sort_keys=True, default=str)
    name = f"{spec.dataset}-{spec.protocol}-{spec.predictor}-s{spec.seed}"
    return f"{file_part(name, unique=False)}-{hashlib.sha256(text.encode()).hexdigest()[:12]}"
