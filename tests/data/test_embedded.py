"""The ETH/UCY copy shipped in the package: verified unpacking, resolution order, damaged archives."""

from __future__ import annotations

import hashlib
import lzma
import os
from pathlib import Path

import pytest

import toolkit.data.scenes as scenes
from toolkit.data.embedded import _tar_bytes, build_archive, unpack_archive
from toolkit.data.scenes import FILE_CHECKSUMS, embedded_archive, locate_data, resolve_data_dir
from toolkit.errors import DataError, DataMissingError


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def user_cache(tmp_path, monkeypatch):
    """An empty temporary user cache, and no ``$TRAJ_DATA_DIR``."""
    root = tmp_path / "cache"
    monkeypatch.setattr(scenes, "user_cache_root", lambda: root)
    monkeypatch.delenv(scenes.DATA_ENV_VAR, raising=False)
    return root


def test_the_package_carries_the_archive():
    archive = embedded_archive()
    assert archive is not None and archive.name == "eth_ucy.tar.xz"
    assert archive.parent == Path(scenes.__file__).parent


def test_embedded_archive_unpacks_to_files_matching_the_table(user_cache):
    root = scenes.embedded_data_dir()
    assert root.parent == user_cache and root.name.startswith("eth_ucy-embedded-")
    files = sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    assert files == sorted(FILE_CHECKSUMS)
    for rel, digest in FILE_CHECKSUMS.items():
        assert _sha(root / rel) == digest, rel
    # no temporary folder is left beside it
    assert [p.name for p in user_cache.iterdir()] == [root.name]


#: Where the public ETH/UCY copy lies beside a checkout on the project's machines.
BESIDE_THE_CHECKOUT = Path(__file__).resolve().parents[3] / "shared" / "data" / "eth_ucy"


def shared_copy(beside: Path = BESIDE_THE_CHECKOUT) -> Path:
    """A copy of the public ETH/UCY files to compare the embedded one with: ``$TRAJ_DATA_DIR``, else the copy
    beside the checkout (``../shared/data/eth_ucy``); without either (a fresh clone), the comparison is skipped,
    saying why. A ``$TRAJ_DATA_DIR`` without data fails."""
    value = os.environ.get(scenes.DATA_ENV_VAR)
    if value:
        if not (Path(value) / "all_data").is_dir():
            pytest.fail(f"{scenes.DATA_ENV_VAR}={value} holds no ETH/UCY copy (no all_data/)")
        return Path(value)
    if (beside / "all_data").is_dir():
        return beside
    pytest.skip(f"no copy of the public files to compare with: {scenes.DATA_ENV_VAR} is unset and {beside} does "
                "not exist (the embedded copy is still checked against FILE_CHECKSUMS)")


def test_embedded_and_shared_copies_are_identical(tmp_path, monkeypatch):
    shared = shared_copy()
    monkeypatch.setattr(scenes, "user_cache_root", lambda: tmp_path / "cache")
    root = scenes.embedded_data_dir()
    assert root.parent == tmp_path / "cache"
    for rel in FILE_CHECKSUMS:
        assert (root / rel).read_bytes() == (shared / rel).read_bytes(), rel


def test_the_archive_is_the_reproducible_build_of_the_shared_copy():
    # compare the tar streams: compressed bytes may differ between liblzma versions
    assert lzma.decompress(embedded_archive().read_bytes()) == _tar_bytes(shared_copy(), FILE_CHECKSUMS)


def test_resolution_order(tmp_path, user_cache, monkeypatch):
    explicit, env = tmp_path / "explicit", tmp_path / "env"
    for d in (explicit, env):
        (d / "all_data").mkdir(parents=True)
    # nothing set and an empty user cache: the embedded copy
    loc = locate_data()
    assert loc.source == "embedded" and loc.path.parent == user_cache
    assert "embedded copy" in loc.detail and "\n" not in loc.detail
    # a filled user cache comes before the embedded copy
    (user_cache / "eth_ucy" / "all_data").mkdir(parents=True)
    assert locate_data().source == "user cache"
    assert resolve_data_dir() == user_cache / "eth_ucy"
    # then $TRAJ_DATA_DIR, then --data-dir
    monkeypatch.setenv(scenes.DATA_ENV_VAR, str(env))
    assert locate_data() == scenes.DataLocation(env, "$TRAJ_DATA_DIR", f"{env} (from $TRAJ_DATA_DIR)")
    assert locate_data(explicit).path == explicit and locate_data(explicit).source == "--data-dir"
    assert resolve_data_dir(explicit) == explicit


def test_an_explicit_directory_without_data_is_an_error_not_skipped(tmp_path, user_cache, monkeypatch):
    with pytest.raises(DataMissingError, match="from --data-dir"):
        locate_data(tmp_path / "nowhere")
    monkeypatch.setenv(scenes.DATA_ENV_VAR, str(tmp_path / "nowhere"))
    with pytest.raises(DataMissingError, match=r"from \$TRAJ_DATA_DIR"):
        locate_data()


def test_download_target_is_never_the_embedded_copy(user_cache):
    assert resolve_data_dir(must_exist=False) == user_cache / "eth_ucy"


def test_an_install_without_the_archive_says_how_to_get_data(user_cache, monkeypatch):
    monkeypatch.setattr(scenes, "embedded_archive", lambda: None)
    with pytest.raises(DataMissingError) as err:
        locate_data()
    message = str(err.value)
    assert "no embedded copy" in message and "data download" in message and "\n" not in message


def _damaged(tmp_path: Path, how: str) -> Path:
    data = embedded_archive().read_bytes()
    bad = tmp_path / "eth_ucy.tar.xz"
    if how == "truncated":
        bad.write_bytes(data[: len(data) // 2])
    elif how == "garbage":
        bad.write_bytes(b"not an archive at all\n" * 10)
    else:  # flipped byte in the middle of the compressed stream
        mid = len(data) // 2
        bad.write_bytes(data[:mid] + bytes([data[mid] ^ 0xFF]) + data[mid + 1 :])
    return bad


@pytest.mark.parametrize("how", ["truncated", "garbage", "flipped"])
def test_a_damaged_archive_is_one_line_and_leaves_nothing(tmp_path, user_cache, how):
    bad = _damaged(tmp_path, how)
    with pytest.raises(DataError) as err:
        scenes.embedded_data_dir(bad)
    message = str(err.value)
    assert "\n" not in message and str(bad) in message
    assert not user_cache.exists() or not any(user_cache.iterdir())


def test_a_wrong_member_is_refused(tmp_path):
    src = tmp_path / "src"
    table = {"all_data/a.txt": hashlib.sha256(b"1 1 0 0\n").hexdigest()}
    (src / "all_data").mkdir(parents=True)
    (src / "all_data" / "a.txt").write_bytes(b"1 1 0 0\n")
    archive = build_archive(src, tmp_path / "a.tar.xz", table)
    wrong = {"all_data/a.txt": "0" * 64}
    with pytest.raises(DataError, match="member all_data/a.txt has sha256"):
        unpack_archive(archive, tmp_path / "out", wrong)
    assert not (tmp_path / "out").exists()
    missing = dict(table, **{"all_data/b.txt": "0" * 64})
    with pytest.raises(DataError, match="lacks 1 file"):
        unpack_archive(archive, tmp_path / "out", missing)
    # a good table unpacks, and a second call reuses the folder
    out = unpack_archive(archive, tmp_path / "out", table)
    stamp = os.stat(out / "all_data" / "a.txt").st_mtime_ns
    assert unpack_archive(archive, tmp_path / "out", table) == out
    assert os.stat(out / "all_data" / "a.txt").st_mtime_ns == stamp


def test_build_refuses_a_file_that_does_not_match(tmp_path):
    (tmp_path / "all_data").mkdir()
    (tmp_path / "all_data" / "a.txt").write_text("changed\n")
    with pytest.raises(DataError, match="checksum mismatch"):
        build_archive(tmp_path, tmp_path / "x.tar.xz", {"all_data/a.txt": "0" * 64})
    assert not (tmp_path / "x.tar.xz").exists()


def test_data_info_names_the_copy_in_use(user_cache, tmp_path):
    from typer.testing import CliRunner

    from cli import app

    res = CliRunner().invoke(app, ["data", "info"])
    assert res.exit_code == 0, res.output
    assert "the embedded copy" in res.output and "24 of 24 files verified" in res.output
    res = CliRunner().invoke(app, ["data", "info", "--data-dir", str(tmp_path / "nowhere")])
    assert res.exit_code == 1 and "from --data-dir" in res.output


def test_without_a_shared_copy_only_the_comparison_is_skipped(tmp_path, monkeypatch):
    monkeypatch.delenv(scenes.DATA_ENV_VAR, raising=False)
    with pytest.raises(pytest.skip.Exception, match="TRAJ_DATA_DIR is unset") as info:
        shared_copy(tmp_path / "nowhere")
    assert str(tmp_path / "nowhere") in str(info.value)
    (tmp_path / "beside" / "all_data").mkdir(parents=True)
    assert shared_copy(tmp_path / "beside") == tmp_path / "beside"
    monkeypatch.setenv(scenes.DATA_ENV_VAR, str(tmp_path / "empty"))
    with pytest.raises(pytest.fail.Exception, match="holds no ETH/UCY copy"):
        shared_copy(tmp_path / "beside")


def test_the_suite_reads_the_embedded_copy_without_traj_data_dir(user_cache):
    from tests.conftest import real_data_dir

    (user_cache / "eth_ucy" / "all_data").mkdir(parents=True)  # a download in the user cache is not used
    assert real_data_dir() == scenes.embedded_data_dir()
    assert real_data_dir().parent == user_cache and real_data_dir().name.startswith("eth_ucy-embedded-")
