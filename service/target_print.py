"""Printable calibration targets: PDF and SVG pages at exact scale.

:func:`make_target_spec` turns the ``handeye target`` options into a
:class:`~solver.problem.TargetSpec`; :func:`layout_page` places its pattern
(:func:`solver.target_pattern.target_pattern`) on a sheet of paper with a
ruler-checkable scale bar and a caption; :func:`write_target` draws the page
with ReportLab as vector graphics, to PDF (page size in PostScript points,
72 per inch, so 1 mm = 72/25.4 pt exactly) or SVG (width and height in mm,
the drawing in points). :func:`target_config_block` is the ``target:``
section of a cell config for the same target.

The pattern is one filled path of all black areas, so rasterisers draw no
hairline seams between neighbouring squares or marker cells.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from solver.problem import TargetSpec
from solver.target_pattern import target_pattern
from solver.targets import inner_corner_grid, validate_target

MM_PER_INCH = 25.4
PT_PER_INCH = 72.0
PT_PER_MM = PT_PER_INCH / MM_PER_INCH

PAPER_MM: dict[str, tuple[float, float]] = {
    "a4": (210.0, 297.0),
    "a3": (297.0, 420.0),
    "letter": (215.9, 279.4),
}
PAGE_MARGIN_MM = 10.0
CAPTION_HEIGHT_MM = 26.0
SCALE_BAR_MM = (100.0, 50.0, 20.0)
FONT = "Helvetica"
FONT_SIZE_PT = 8.0

DEFAULTS = {
    "checkerboard": {"rows": 6, "cols": 9, "square_mm": 20.0},
    "charuco": {"rows": 6, "cols": 9, "square_mm": 20.0, "marker_mm": 15.0,
                "dict": "DICT_5X5_100"},
    "apriltag": {"marker_mm": 120.0, "dict": "36h11", "id": 0},
}


class TargetPrintError(ValueError):
    """Options that give no printable target; the message names the option."""


@dataclass
class PageLayout:
    """Where everything goes on the page (mm, origin top-left, y down).

    Attributes
    ----------
    paper : paper name; ``landscape`` whether the sheet is turned.
    page_mm : (width, height) of the sheet as laid out.
    origin_mm : page position of the target frame's origin.
    rects_mm : (N, 4) black rectangles ``x0, y0, x1, y1`` on the page.
    scale_bar_mm : length of the scale bar; ``scale_bar_at_mm`` its left end.
    caption : lines of text printed under the pattern.
    caption_at_mm : page position of the first caption line's baseline.
    """

    paper: str
    landscape: bool
    page_mm: tuple[float, float]
    origin_mm: tuple[float, float]
    rects_mm: list[tuple[float, float, float, float]]
    scale_bar_mm: float
    scale_bar_at_mm: tuple[float, float]
    caption: list[str] = field(default_factory=list)
    caption_at_mm: tuple[float, float] = (0.0, 0.0)


def _positive(name: str, value: float | None) -> float:
    if value is None or not value > 0:
        raise TargetPrintError(f"--{name} must be > 0 (got {value})")
    return float(value)


def make_target_spec(
    type: str,
    rows: int | None = None,
    cols: int | None = None,
    square_mm: float | None = None,
    marker_mm: float | None = None,
    dictionary: str | None = None,
    tag_id: int | None = None,
) -> TargetSpec:
    """The target the ``handeye target`` options describe (defaults filled in).

    ``rows``/``cols`` count squares (not inner corners) down and across;
    ``marker_mm`` is the ChArUco marker side or the AprilTag side (outer edge
    of the black border); ``dictionary`` the ChArUco dictionary
    (``DICT_5X5_100``) or the AprilTag family (``36h11``). Raises
    :class:`TargetPrintError` naming the option.
    """
    if type not in DEFAULTS:
        raise TargetPrintError(f"--type {type!r} is unknown; expected one of {sorted(DEFAULTS)}")
    d = DEFAULTS[type]
    if type == "apriltag":
        side = _positive("marker-mm", d["marker_mm"] if marker_mm is None else marker_mm)
        spec = TargetSpec(
            type="apriltag", family=dictionary or d["dict"],
            tag_id=d["id"] if tag_id is None else int(tag_id), size_m=side / 1000.0,
        )
    else:
        square = _positive("square-mm", d["square_mm"] if square_mm is None else square_mm)
        marker = 0.0
        if type == "charuco":
            marker = _positive("marker-mm", d["marker_mm"] if marker_mm is None else marker_mm)
        spec = TargetSpec(
            type=type, squares_x=int(d["cols"] if cols is None else cols),
            squares_y=int(d["rows"] if rows is None else rows),
            square_size_m=square / 1000.0, marker_size_m=marker / 1000.0,
            dictionary=(dictionary or d["dict"]) if type == "charuco" else "",
        )
    try:
        validate_target(spec)
    except ValueError as e:
        raise TargetPrintError(_option_names(str(e))) from None
    return spec


def _option_names(message: str) -> str:
    """A validation message in terms of the command's options."""
    for key, option in (
        ("target.squares_x/squares_y", "--cols/--rows"), ("target.squares_x", "--cols"),
        ("target.squares_y", "--rows"), ("target.square_size_m", "--square-mm (in m)"),
        ("target.marker_size_m", "--marker-mm (in m)"), ("target.size_m", "--marker-mm (in m)"),
        ("target.dictionary", "--dict"), ("target.family", "--dict"), ("target.tag_id", "--id"),
    ):
        message = message.replace(key, option)
    return message


def target_config_block(spec: TargetSpec) -> dict:
    """The config's ``target:`` mapping for ``spec`` (keys of ``TargetConfig``)."""
    if spec.type == "apriltag":
        return {"target": {"type": "apriltag", "family": spec.family, "id": int(spec.tag_id),
                           "size_m": round(float(spec.size_m), 9)}}
    block = {"type": spec.type, "squares_x": int(spec.squares_x),
             "squares_y": int(spec.squares_y),
             "square_size_m": round(float(spec.square_size_m), 9)}
    if spec.type == "charuco":
        block["marker_size_m"] = round(float(spec.marker_size_m), 9)
        block["dictionary"] = spec.dictionary
    return {"target": block}


def target_config_text(spec: TargetSpec) -> str:
    """The ``target:`` block as YAML text, ready to paste into a config."""
    return yaml.safe_dump(target_config_block(spec), sort_keys=False)


def _describe(spec: TargetSpec) -> tuple[str, str]:
    """(title, what to measure) of the caption."""
    if spec.type == "apriltag":
        side = spec.size_m * 1000
        return (
            f"AprilTag {spec.family} id {spec.tag_id}, {side:.3f} mm",
            f"the black square (outer edge of its border) must measure {side:.3f} mm",
        )
    nx, ny = inner_corner_grid(spec)
    s = spec.square_size_m * 1000
    title = (
        f"{spec.type} {spec.squares_x} x {spec.squares_y} squares of {s:.3f} mm "
        f"({nx} x {ny} inner corners)"
    )
    if spec.type == "charuco":
        title += f", markers {spec.marker_size_m * 1000:.3f} mm {spec.dictionary}"
    across = spec.squares_x * s
    return title, (
        f"one square must measure {s:.3f} mm, the {spec.squares_x} squares across "
        f"{across:.1f} mm"
    )


def layout_page(spec: TargetSpec, paper: str = "a4") -> PageLayout:
    """Place ``spec``'s pattern, scale bar and caption on ``paper``.

    The pattern with its white margin is centred across the sheet, the
    caption and scale bar below it; the sheet is turned to landscape when the
    pattern only fits that way. Raises :class:`TargetPrintError` when it fits
    neither way (naming the size needed).
    """
    key = paper.lower()
    if key not in PAPER_MM:
        raise TargetPrintError(f"--paper {paper!r} is unknown; expected one of {sorted(PAPER_MM)}")
    pattern = target_pattern(spec)
    x0, y0, x1, y1 = (v * 1000.0 for v in pattern.extent_m)
    quiet = pattern.quiet_m * 1000.0
    need_w = x1 - x0 + 2 * quiet
    need_h = y1 - y0 + 2 * quiet + CAPTION_HEIGHT_MM
    w, h = PAPER_MM[key]
    landscape = None
    for turned in (False, True):
        pw, ph = (h, w) if turned else (w, h)
        if need_w <= pw - 2 * PAGE_MARGIN_MM and need_h <= ph - 2 * PAGE_MARGIN_MM:
            landscape = turned
            break
    if landscape is None:
        raise TargetPrintError(
            f"--paper {paper}: the target needs {need_w:.0f} x {need_h:.0f} mm with its margin "
            f"and caption, more than the sheet's {w - 2 * PAGE_MARGIN_MM:.0f} x "
            f"{h - 2 * PAGE_MARGIN_MM:.0f} mm printable area either way round: use a larger "
            "paper or a smaller target"
        )
    pw, ph = (h, w) if landscape else (w, h)
    top = PAGE_MARGIN_MM + max(0.0, (ph - 2 * PAGE_MARGIN_MM - need_h) / 3)
    left = (pw - (x1 - x0)) / 2
    ox, oy = left - x0, top + quiet - y0
    rects = [
        (ox + 1000 * a, oy + 1000 * b, ox + 1000 * c, oy + 1000 * d)
        for a, b, c, d in pattern.rects_m
    ]
    bar = next(b for b in SCALE_BAR_MM if b <= pw - 2 * PAGE_MARGIN_MM)
    caption_top = oy + y1 + quiet
    title, measure = _describe(spec)
    sheet = ("Letter" if key == "letter" else key.upper()) + (" landscape" if landscape else "")
    caption = [
        f"handeye target: {title}",
        f"Print at 100 % (actual size, no fit to page) on {sheet}. Check with a ruler: "
        f"{measure}; the scale bar is {bar:.0f} mm.",
        "Target frame: origin at the first inner corner from the top-left, x to the right, "
        "y down, z into the print." if spec.type != "apriltag" else
        "Target frame: origin at the top-left corner of the black square, x to the right, "
        "y down, z into the print.",
    ]
    return PageLayout(
        paper=key, landscape=landscape, page_mm=(pw, ph), origin_mm=(ox, oy), rects_mm=rects,
        scale_bar_mm=bar, scale_bar_at_mm=((pw - bar) / 2, caption_top + 6.0),
        caption=caption, caption_at_mm=(PAGE_MARGIN_MM, caption_top + 16.0),
    )


def _drawing(layout: PageLayout):
    """The page as a ReportLab drawing in points (y up, as PDF has it)."""
    from reportlab.graphics.shapes import Drawing, Line, Path, Rect, String
    from reportlab.lib import colors

    pw, ph = layout.page_mm
    d = Drawing(pw * PT_PER_MM, ph * PT_PER_MM)

    def pt(x_mm: float, y_mm: float) -> tuple[float, float]:
        return x_mm * PT_PER_MM, (ph - y_mm) * PT_PER_MM

    path = Path(fillColor=colors.black, strokeColor=None, strokeWidth=0, fillMode=1)
    for x0, y0, x1, y1 in layout.rects_mm:
        path.moveTo(*pt(x0, y0))
        path.lineTo(*pt(x1, y0))
        path.lineTo(*pt(x1, y1))
        path.lineTo(*pt(x0, y1))
        path.closePath()
    d.add(path)
    bx, by = layout.scale_bar_at_mm
    height = 2.5
    for k in range(int(round(layout.scale_bar_mm / 10))):
        x, y = pt(bx + 10 * k, by)
        d.add(Rect(x, y - height * PT_PER_MM, 10 * PT_PER_MM, height * PT_PER_MM,
                   fillColor=colors.black if k % 2 == 0 else colors.white,
                   strokeColor=colors.black, strokeWidth=0.3))
    for k in range(int(round(layout.scale_bar_mm)) + 1):
        tick = 1.5 if k % 10 == 0 else (1.0 if k % 5 == 0 else 0.6)
        x, y = pt(bx + k, by)
        d.add(Line(x, y, x, y + tick * PT_PER_MM, strokeColor=colors.black, strokeWidth=0.2))
    for label, at in (("0", bx), (f"{layout.scale_bar_mm:.0f} mm", bx + layout.scale_bar_mm)):
        x, y = pt(at, by - height - 3.0)
        d.add(String(x, y, label, fontName=FONT, fontSize=FONT_SIZE_PT, textAnchor="middle"))
    cx, cy = layout.caption_at_mm
    for k, line in enumerate(layout.caption):
        x, y = pt(cx, cy + 4.0 * k)
        d.add(String(x, y, line, fontName=FONT, fontSize=FONT_SIZE_PT))
    return d


def _svg_in_mm(text: str, page_mm: tuple[float, float]) -> str:
    """Give the SVG root a physical size in mm (its drawing is in points)."""
    w, h = page_mm
    root = re.search(r"<svg\b[^>]*>", text)
    if root is None:
        raise RuntimeError("ReportLab wrote no <svg> element")
    tag = root.group(0)
    new = re.sub(r'\swidth="[^"]*"', f' width="{w:g}mm"', tag, count=1)
    new = re.sub(r'\sheight="[^"]*"', f' height="{h:g}mm"', new, count=1)
    box = f'0 0 {w * PT_PER_MM:.6f} {h * PT_PER_MM:.6f}'
    if "viewBox" in new:
        new = re.sub(r'viewBox="[^"]*"', f'viewBox="{box}"', new, count=1)
    else:
        new = new[:-1] + f' viewBox="{box}">'
    text = text.replace(tag, new, 1)
    # ReportLab flips y with the page height rounded to whole points: use it exact.
    return re.sub(r"scale\(1,-1\) translate\(0,-[0-9.]+\)",
                  f"scale(1,-1) translate(0,-{h * PT_PER_MM:.6f})", text, count=1)


def write_target(path: str | Path, spec: TargetSpec, paper: str = "a4") -> PageLayout:
    """Write the printable page of ``spec`` to ``path`` (``.pdf`` or ``.svg``).

    Returns the layout drawn. Raises :class:`TargetPrintError` for another
    extension or a target that does not fit the paper.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".pdf", ".svg"):
        raise TargetPrintError(f"-o {path}: the file must end in .pdf or .svg")
    layout = layout_page(spec, paper)
    drawing = _drawing(layout)
    if suffix == ".pdf":
        from reportlab.graphics import renderPDF

        title, _ = _describe(spec)
        renderPDF.drawToFile(drawing, str(path), msg=f"handeye target: {title}")
    else:
        from reportlab.graphics import renderSVG

        text = renderSVG.drawToString(drawing)
        path.write_text(_svg_in_mm(text, layout.page_mm))
    return layout
