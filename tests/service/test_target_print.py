"""Printable targets: printed at 100 % they are found by the detector at their
declared size, and the printed config block describes them."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from service.cli import main
from service.config import TargetConfig
from service.target_print import (
    PAPER_MM,
    PT_PER_MM,
    TargetPrintError,
    make_target_spec,
    target_config_block,
    write_target,
)
from solver.detection import detect_target
from solver.targets import inner_corner_grid, target_points
from tests.system_parts import require_program

DPI = 150
PX_PER_MM = DPI / 25.4


def _rasterise(pdf: Path, dpi: int = DPI) -> np.ndarray:
    pdftoppm = require_program("pdftoppm", "poppler-utils")
    out = pdf.with_suffix("")
    subprocess.run([pdftoppm, "-r", str(dpi), "-gray", "-png", "-singlefile", str(pdf),
                    str(out)], check=True, timeout=60)
    image = cv2.imread(str(out) + ".png", cv2.IMREAD_GRAYSCALE)
    assert image is not None
    return image


def _square_px(det, spec) -> float:
    """Mean distance between neighbouring corners along rows and columns [px]."""
    if spec.type == "apriltag":
        return float(np.mean(np.linalg.norm(det.corners_px - np.roll(det.corners_px, 1, 0),
                                            axis=1)))
    nx, ny = inner_corner_grid(spec)
    grid = np.full((ny * nx, 2), np.nan)
    grid[det.ids] = det.corners_px
    grid = grid.reshape(ny, nx, 2)
    steps = np.concatenate([
        np.linalg.norm(np.diff(grid, axis=1), axis=-1).ravel(),
        np.linalg.norm(np.diff(grid, axis=0), axis=-1).ravel(),
    ])
    return float(np.nanmean(steps))


@pytest.mark.parametrize(
    ("kind", "options", "paper"),
    [
        ("checkerboard", {"rows": 6, "cols": 9, "square_mm": 20.0}, "a4"),
        ("charuco", {"rows": 7, "cols": 10, "square_mm": 24.0, "marker_mm": 18.0}, "a3"),
        ("apriltag", {"marker_mm": 100.0, "dictionary": "36h11", "tag_id": 5}, "letter"),
    ],
)
def test_printed_pdf_is_detected_at_its_declared_size(tmp_path, kind, options, paper) -> None:
    spec = make_target_spec(kind, **options)
    pdf = tmp_path / f"{kind}.pdf"
    write_target(pdf, spec, paper)
    image = _rasterise(pdf)
    det = detect_target(image, spec)
    assert det is not None
    assert len(det.ids) == len(target_points(spec)[0])
    side_mm = spec.size_m * 1000 if kind == "apriltag" else spec.square_size_m * 1000
    assert _square_px(det, spec) == pytest.approx(side_mm * PX_PER_MM, rel=0.005)


def test_pdf_page_is_the_paper_size_in_points(tmp_path) -> None:
    pdf = tmp_path / "t.pdf"
    layout = write_target(pdf, make_target_spec("checkerboard"), "a4")
    box = re.search(rb"/MediaBox\s*\[\s*([\d.\s]+)\]", pdf.read_bytes())
    assert box is not None
    x0, y0, x1, y1 = (float(v) for v in box.group(1).split())
    w, h = PAPER_MM["a4"][::-1] if layout.landscape else PAPER_MM["a4"]
    assert (x1 - x0, y1 - y0) == pytest.approx((w * PT_PER_MM, h * PT_PER_MM), abs=0.01)


def test_svg_has_its_physical_size_in_mm(tmp_path) -> None:
    svg = tmp_path / "t.svg"
    layout = write_target(svg, make_target_spec("apriltag"), "a4")
    root = re.search(r"<svg\b[^>]*>", svg.read_text()).group(0)
    w, h = layout.page_mm
    assert f'width="{w:g}mm"' in root and f'height="{h:g}mm"' in root
    box = [float(v) for v in re.search(r'viewBox="([^"]*)"', root).group(1).split()]
    assert box == pytest.approx([0, 0, w * PT_PER_MM, h * PT_PER_MM])


def test_svg_squares_are_the_declared_size(tmp_path) -> None:
    svg = tmp_path / "t.svg"
    spec = make_target_spec("checkerboard", square_mm=17.5)
    write_target(svg, spec, "a4")
    first = re.search(r'<path d="([^"]*)"', svg.read_text()).group(1)
    xs = [float(v) for v in re.findall(r"[ML] ([\d.]+) [\d.]+", first)[:4]]
    assert max(xs) - min(xs) == pytest.approx(17.5 * PT_PER_MM, abs=1e-4)


@pytest.mark.parametrize("kind", ["checkerboard", "charuco", "apriltag"])
def test_config_block_describes_the_printed_target(kind) -> None:
    spec = make_target_spec(kind)
    assert TargetConfig.model_validate(target_config_block(spec)["target"]).spec() == spec


def test_a_target_too_large_for_the_paper_is_refused_naming_the_paper() -> None:
    spec = make_target_spec("checkerboard", rows=9, cols=12, square_mm=30.0)
    with pytest.raises(TargetPrintError, match="--paper a4"):
        write_target("unused.pdf", spec, "a4")


def test_cli_writes_the_target_and_prints_the_config_block(tmp_path, capsys) -> None:
    out = tmp_path / "board.pdf"
    code = main(["target", "--type", "charuco", "--rows", "5", "--cols", "7", "--square-mm",
                 "30", "--marker-mm", "22", "--dict", "DICT_4X4_50", "--paper", "a3",
                 "-o", str(out)])
    assert code == 0 and out.stat().st_size > 0
    text = capsys.readouterr().out
    assert "square_size_m: 0.03" in text and "dictionary: DICT_4X4_50" in text


def test_cli_names_the_bad_option_and_exits_2(tmp_path, capsys) -> None:
    code = main(["target", "--type", "checkerboard", "--rows", "6", "--cols", "8",
                 "-o", str(tmp_path / "x.pdf")])
    assert code == 2
    err = capsys.readouterr().err
    assert "--cols/--rows" in err and "Traceback" not in err
    assert not (tmp_path / "x.pdf").exists()
