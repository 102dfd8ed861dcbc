"""The "Use it from Python" page's example (docs/python.md) runs as written."""

from __future__ import annotations

import re
from pathlib import Path

PAGE = Path(__file__).resolve().parents[1] / "docs" / "python.md"


def python_example() -> str:
    section = PAGE.read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.DOTALL)
    assert len(blocks) == 1
    return blocks[0]


def test_use_it_from_python(data_dir, monkeypatch, capsys):
    monkeypatch.setenv("TRAJ_DATA_DIR", str(data_dir))
    namespace = {"__name__": "__main__"}
    exec(compile(python_example(), str(PAGE), "exec"), namespace)  # noqa: S102 - the page's own code
    board = namespace["board"]
    assert list(board.columns[:3]) == ["dataset", "protocol", "predictor"]
    ok = board[board["dataset"] == "eth"].set_index("predictor")
    assert set(ok.index) == {"cv", "kalman-cv", "stand-still"}
    assert (ok["status"] == "ok").all() and (ok["n_windows"] == 99).all()
    assert ok.loc["cv", "nll"] != ok.loc["cv", "nll"]  # deterministic: NaN, not zero
    assert ok.loc["stand-still", "nll"] > 0
    assert "stand-still" in capsys.readouterr().out
    from toolkit.predictors.registry import registered_predictors

    assert "stand-still" not in registered_predictors()
