"""Figures and the HTML report of a saved run: files at the requested resolution, and the report in a real browser."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest

from toolkit.reporting.figures import draw_figures
from toolkit.reporting.plots import FigureOptions
from toolkit.reporting.report import write_leaderboard_report
from toolkit.results.leaderboard import read_leaderboard

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def assert_drawn(png: Path, dpi: int) -> None:
    from PIL import Image

    with Image.open(png) as img:
        assert img.info.get("dpi") == pytest.approx((dpi, dpi), abs=0.5), (png, img.info.get("dpi"))
        pixels = np.asarray(img.convert("L"), dtype=float) / 255.0
    assert min(pixels.shape) > 300, (png, pixels.shape)
    assert pixels.std() > 0.05, f"{png} looks blank"
    assert (pixels < 0.5).mean() > 0.005, f"{png} has almost no ink"


@pytest.mark.slow
@pytest.mark.parametrize("formats,dpi", [(("png", "pdf"), 200), (("png",), 120)])
def test_figures_exist_in_every_format_at_the_requested_dpi(tmp_path: Path, saved_leaderboard: Path, formats,
                                                            dpi: int) -> None:
    paths = draw_figures(saved_leaderboard, "all", tmp_path, options=FigureOptions(formats, dpi))
    kinds = {p.name.split("_")[0] for p in paths}
    assert kinds == {"window", "covariance", "reliability", "rank", "steps"}
    for png in paths:
        assert png.suffix == ".png"
        assert_drawn(png, dpi)
        pdf = png.with_suffix(".pdf")
        if "pdf" in formats:
            assert pdf.read_bytes()[:5] == b"%PDF-" and pdf.stat().st_size > 5000, pdf
        else:
            assert not pdf.exists()


def test_figure_options_refuse_unknown_formats_in_one_line() -> None:
    from toolkit.errors import ConfigError

    with pytest.raises(ConfigError, match="did you mean 'png'"):
        FigureOptions.parse("pgn")
    assert FigureOptions.parse("PNG, pdf").formats == ("png", "pdf")


@pytest.mark.slow
def test_report_tells_of_each_figure_as_it_is_written(tmp_path: Path, saved_leaderboard: Path) -> None:
    import re

    from tests.test_cli import run_cli

    out = tmp_path / "report.html"
    proc = run_cli("report", str(saved_leaderboard), "--out", str(out), "--figure-format", "png")
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip().startswith("figure ")]
    pngs = sorted(p.name for p in (tmp_path / "report.figures").glob("*.png"))
    assert len(lines) == len(pngs) >= 5, proc.stderr
    for k, line in enumerate(lines, 1):
        assert re.fullmatch(rf"\s*figure {k}: \S+\.png \(\d+\.\d s\)", line), line
    assert sorted(line.split()[2] for line in lines) == pngs
    assert proc.stdout.strip() == f"report: {out}"  # progress on stderr, the result on stdout


def test_leaky_rows_are_flagged_in_the_report(tmp_path: Path, saved_leaderboard: Path) -> None:
    rows = list(csv.DictReader(saved_leaderboard.open()))
    for r in rows:
        r.update(protocol="random", leaky="true")
    leaky_csv = tmp_path / "leaky.csv"
    with leaky_csv.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    html = write_leaderboard_report(leaky_csv, tmp_path / "leaky.html", figures=False).read_text()
    assert html.count('class="badge leaky"') == 2  # eth and the mean, each flagged
    assert "eth · random (LEAKY)" in html  # and in the contents


@pytest.mark.slow
def test_report_in_a_real_browser(tmp_path: Path, saved_leaderboard: Path) -> None:
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).is_file() and not shutil.which("chromium"):
        pytest.fail("Chromium is missing: apt-get install -y chromium (.ci/run does it)")
    report = write_leaderboard_report(saved_leaderboard, tmp_path / "report.html")
    html = report.read_text()
    assert "<script src" not in html and "<link" not in html and "http" not in html.split("<body>")[1]
    rows = [r for r in read_leaderboard(saved_leaderboard) if r["dataset"] == "eth"]
    by_ade = [r["predictor"] for r in sorted(rows, key=lambda r: r["ade"])]

    errors: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.on("console", lambda msg: errors.append(msg.text) if msg.type == "error" else None)
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.goto(report.as_uri())
            page.wait_for_load_state("load")

            table = page.locator("#table-eth-within")
            predictors = lambda: table.locator("tbody tr td:first-child").all_inner_texts()  # noqa: E731
            assert sorted(p.strip() for p in predictors()) == sorted(r["predictor"] for r in rows)
            assert page.locator("#table-mean-within tbody tr").count() == len(rows)
            headers = table.locator("thead th").all_inner_texts()
            assert headers[:4] == ["predictor", "n", "ade", "fde"] and "coverage_95" in headers

            table.locator("thead th", has_text="predictor").click()
            assert [p.strip() for p in predictors()] == sorted(r["predictor"] for r in rows)
            ade = table.locator("thead th", has_text="ade").first
            ade.click()
            assert [p.strip() for p in predictors()] == by_ade
            assert ade.get_attribute("aria-sort") == "ascending"
            ade.click()
            assert [p.strip() for p in predictors()] == by_ade[::-1]
            # a deterministic predictor has no coverage: it stays last either way
            coverage = table.locator("thead th", has_text="coverage_95")
            coverage.click()
            assert predictors()[-1].strip() == "cv"
            coverage.click()
            assert predictors()[-1].strip() == "cv"

            widths = page.evaluate("[...document.images].map(i => i.complete ? i.naturalWidth : 0)")
            assert len(widths) >= 4 and all(w > 0 for w in widths), widths
            captions = page.locator("figcaption").all_inner_texts()
            assert len(captions) == len(widths) and all(len(c) > 60 for c in captions)
            # the rank histogram sits beside the reliability diagram and says how to read it
            srcs = page.evaluate("[...document.images].map(i => i.alt)")
            rank = next(i for i, alt in enumerate(srcs) if alt == "rank histogram, eth")
            assert srcs[rank - 1] == "reliability diagram, eth"
            assert "U shape" in captions[rank] and "under-dispersed" in captions[rank] and "over-dispersed" in \
                captions[rank]
            assert page.locator("nav.toc a").count() >= 6

            table.locator("thead th", has_text="ade").first.click()
            shot = tmp_path / "report.png"
            page.screenshot(path=str(shot), full_page=True)
        finally:
            browser.close()
    assert errors == []
    assert shot.stat().st_size > 50_000
    print(f"screenshot of the report: {shot}")


def test_reproduce_comparison_includes_the_reference_and_flags_the_leaky_split() -> None:
    from toolkit.experiments.reproduce import COMPARISON_COLUMNS, comparison_rows, findings_markdown, format_comparison
    from toolkit.reporting.report import markdown_html

    def rows(protocol: str, leaky: bool) -> list[dict]:
        return [{"dataset": d, "protocol": protocol, "predictor": p, "status": "ok", "leaky": leaky, "ade": 0.5,
                 "fde": 1.0, "ade_lo": 0.4, "ade_hi": 0.6} for d in ("eth", "zara1", "zara2") for p in ("lstm", "cv")]

    comparison = comparison_rows({"random": rows("random", True), "within": rows("within", False)})
    cv = [r for r in comparison if r["predictor"] == "cv"]
    assert len(cv) == 6 and all(r["paper_ade"] is None and r["ade"] == 0.5 for r in cv)
    lstm = next(r for r in comparison if r["predictor"] == "lstm" and r["dataset"] == "eth")
    assert lstm["ade_diff"] == pytest.approx(0.5 - 0.54)
    text = format_comparison(comparison)
    assert "random: ours beside the paper · LEAKY" in text and "within: ours beside the paper\n" in text
    headers = [h for _, h, _ in COMPARISON_COLUMNS]
    assert len(set(headers)) == len(headers)  # no two columns called the same
    header = next(line for line in text.splitlines() if line.startswith("predictor"))
    assert all(h in header for h in headers) and max(len(line) for line in text.splitlines()) <= 100
    html = markdown_html(findings_markdown(["Under `random`, ours is lower.", "  - ETH: lower."]))
    assert "<code>random</code>" in html and "<ul>\n<li>ETH: lower.</li>\n</ul>" in html and "`" not in html
