"""Fetching and verifying the data files (toolkit.data.scenes.download_data), offline.

The downloads read ``file://`` URLs of a temporary copy of the real data, so
the test needs no network; the public URL table is checked for form only.
"""

from __future__ import annotations

import hashlib
import re
import shutil
import urllib.request
from pathlib import Path

import pytest

import toolkit.data.scenes as datasets
from toolkit.data.scenes import (
    DOWNLOAD_URLS,
    FILE_CHECKSUMS,
    SCENES,
    download_data,
    resolve_data_dir,
    scene_files,
    verify_data,
)
from toolkit.errors import ConfigError, DataError


@pytest.fixture(autouse=True)
def _no_mirror_from_the_environment(monkeypatch):
    monkeypatch.delenv("TRAJ_DATA_URL", raising=False)


@pytest.fixture(scope="module")
def source_copy(data_dir, tmp_path_factory) -> Path:
    """A temporary copy of the 24 data files, standing in for the public mirror."""
    root = tmp_path_factory.mktemp("mirror")
    for rel in FILE_CHECKSUMS:
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(data_dir / rel, root / rel)
    return root


def file_urls(root: Path) -> dict[str, str]:
    return {rel: (root / rel).as_uri() for rel in FILE_CHECKSUMS}


@pytest.fixture
def count_fetches(monkeypatch):
    """Count the URLs ``download_data`` opens."""
    opened: list[str] = []
    real = urllib.request.urlopen

    def counting(url, *args, **kwargs):
        opened.append(url)
        return real(url, *args, **kwargs)

    monkeypatch.setattr(urllib.request, "urlopen", counting)
    return opened


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _leftovers(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if p.is_file() and p.name.endswith(".tmp")]


def test_the_checksums_are_those_of_the_shared_data(data_dir):
    assert len(FILE_CHECKSUMS) == 24
    assert set(verify_data(data_dir).values()) == {"ok"}


def test_download_fetches_and_verifies_every_file(tmp_path, source_copy, count_fetches):
    target = tmp_path / "data"
    assert download_data(target, urls=file_urls(source_copy), progress=False) == target
    assert len(count_fetches) == 24
    assert verify_data(target) == {rel: "ok" for rel in FILE_CHECKSUMS}
    for rel, digest in FILE_CHECKSUMS.items():
        assert _sha(target / rel) == digest
    assert _leftovers(target) == []
    # the result is a data directory the toolkit can use
    assert resolve_data_dir(target) == target


def test_correct_files_are_not_fetched_again(tmp_path, source_copy, count_fetches):
    target = tmp_path / "data"
    download_data(target, urls=file_urls(source_copy), progress=False)
    count_fetches.clear()
    download_data(target, urls=file_urls(source_copy), progress=False)
    assert count_fetches == []
    # one file missing, one damaged: exactly those two are fetched
    (target / "val/biwi_eth_val.txt").unlink()
    with open(target / "all_data/students003.txt", "ab") as fh:
        fh.write(b"1\t2\t3\t4\n")
    download_data(target, urls=file_urls(source_copy), progress=False)
    assert sorted(Path(u).name for u in count_fetches) == ["biwi_eth_val.txt", "students003.txt"]
    assert set(verify_data(target).values()) == {"ok"}


def test_mirror_template_and_environment_variable(tmp_path, source_copy, monkeypatch):
    template = source_copy.as_uri() + "/{path}"
    download_data(tmp_path / "a", url_template=template, progress=False)
    assert set(verify_data(tmp_path / "a").values()) == {"ok"}
    monkeypatch.setenv("TRAJ_DATA_URL", template)
    download_data(tmp_path / "b", urls={}, progress=False)  # the table is not consulted
    assert set(verify_data(tmp_path / "b").values()) == {"ok"}


def test_template_in_the_social_gan_layout(tmp_path, source_copy):
    # a mirror laid out as <scene>/<split>/<file>
    mirror = tmp_path / "sgan"
    for rel in FILE_CHECKSUMS:
        url = datasets._url_for(rel, "{scene}/{split}/{file}")
        (mirror / url).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source_copy / rel, mirror / url)
    assert datasets._url_for("train/students003_train.txt", "{scene}/{split}/{file}") == (
        "univ/train/students003_train.txt"
    )
    assert datasets._url_for("all_data/crowds_zara03.txt", "{scene}/{split}/{file}") == (
        "zara2/test/crowds_zara03.txt"
    )
    download_data(tmp_path / "data", url_template=mirror.as_uri() + "/{scene}/{split}/{file}", progress=False)
    assert set(verify_data(tmp_path / "data").values()) == {"ok"}


def test_corrupt_source_names_the_file_and_the_mismatch(tmp_path, source_copy):
    bad_source = tmp_path / "bad"
    shutil.copytree(source_copy, bad_source)
    victim = bad_source / "train/crowds_zara02_train.txt"
    victim.write_bytes(victim.read_bytes().replace(b"1", b"7", 1))  # one digit changed, same size
    target = tmp_path / "data"
    with pytest.raises(DataError) as err:
        download_data(target, urls=file_urls(bad_source), progress=False)
    message = str(err.value)
    assert "train/crowds_zara02_train.txt" in message and "checksum mismatch" in message
    assert FILE_CHECKSUMS["train/crowds_zara02_train.txt"][:12] in message
    assert "\n" not in message
    assert not (target / "train/crowds_zara02_train.txt").exists()
    assert _leftovers(target) == []
    # files fetched before the bad one are complete and correct
    status = verify_data(target)
    assert all(v in ("ok", "missing") for v in status.values()) and "ok" in status.values()


def test_damaged_local_file_is_replaced_not_kept(tmp_path, source_copy):
    target = tmp_path / "data"
    download_data(target, urls=file_urls(source_copy), progress=False)
    (target / "val/uni_examples_val.txt").write_text("garbage\n")
    assert verify_data(target)["val/uni_examples_val.txt"] == "checksum mismatch"
    download_data(target, urls=file_urls(source_copy), progress=False)
    assert verify_data(target)["val/uni_examples_val.txt"] == "ok"


@pytest.mark.parametrize(
    "url",
    ["file:///nonexistent/dir/biwi_eth.txt", "http://127.0.0.1:9/biwi_eth.txt", "not a url"],
)
def test_unreachable_url_is_data_error(tmp_path, source_copy, url):
    urls = file_urls(source_copy)
    urls["all_data/biwi_eth.txt"] = url
    with pytest.raises(DataError) as err:
        download_data(tmp_path / "data", urls=urls, progress=False, timeout=2.0)
    assert "all_data/biwi_eth.txt" in str(err.value) and "could not fetch" in str(err.value)
    assert not (tmp_path / "data/all_data/biwi_eth.txt").exists()


def test_a_file_without_url_is_config_error(tmp_path, source_copy):
    urls = file_urls(source_copy)
    del urls["val/students001_val.txt"]
    with pytest.raises(ConfigError, match="val/students001_val.txt"):
        download_data(tmp_path / "data", urls=urls, progress=False)


def test_public_url_table_is_pinned_and_complete():
    assert set(DOWNLOAD_URLS) == set(FILE_CHECKSUMS)
    pattern = re.compile(r"^https://raw\.githubusercontent\.com/[\w.-]+/[\w.+-]+/[0-9a-f]{40}/[\w/.+-]+\.txt$")
    commits = set()
    for rel, url in DOWNLOAD_URLS.items():
        assert pattern.match(url), url
        assert url.rsplit("/", 1)[1] == rel.rsplit("/", 1)[1]
        commits.add(url.split("/")[5])
    assert commits == {datasets.DOWNLOAD_COMMIT}
    assert datasets._url_for("train/biwi_eth_train.txt") == DOWNLOAD_URLS["train/biwi_eth_train.txt"]


def test_scene_lookup():
    assert scene_files(" ETH ").test_files == ("biwi_eth",)
    assert SCENES["univ"].all_files == ("students001", "students003", "uni_examples")
    with pytest.raises(ConfigError, match=r"unknown dataset 'atlantis'.*eth.*zara2"):
        scene_files("atlantis")


def test_downloaded_files_get_the_usual_permissions(tmp_path, source_copy):
    import os
    import stat

    umask = os.umask(0)
    os.umask(umask)
    target = tmp_path / "data"
    download_data(target, urls=file_urls(source_copy), progress=False)
    mode = stat.S_IMODE((target / "all_data/biwi_eth.txt").stat().st_mode)
    # a shared data cache must be readable by others, as any file created under the umask
    assert mode == 0o666 & ~umask, oct(mode)


def test_the_sizes_are_those_of_the_shared_data(data_dir):
    assert set(datasets.FILE_SIZES) == set(FILE_CHECKSUMS)
    assert all((data_dir / rel).stat().st_size == size for rel, size in datasets.FILE_SIZES.items())


def test_an_endless_response_is_cut_off_at_the_known_size(tmp_path, source_copy, count_fetches):
    urls = file_urls(source_copy)
    urls["train/biwi_hotel_train.txt"] = "file:///dev/zero"  # a mirror that never stops sending
    with pytest.raises(DataError) as err:
        download_data(tmp_path / "data", urls=urls, progress=False)
    message = str(err.value)
    assert "train/biwi_hotel_train.txt" in message and "larger than its known size" in message
    assert str(datasets.FILE_SIZES["train/biwi_hotel_train.txt"]) in message and "\n" not in message
    assert not (tmp_path / "data/train/biwi_hotel_train.txt").exists() and _leftovers(tmp_path / "data") == []
