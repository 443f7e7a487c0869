"""QGIS styles (QML) for collar's layers: the paper's part colours, d_n / λ / ε / Δz graduated
with legends that say what 0 and 1 mean, borders by role, scale limits for big layers.

The QML is the subset QGIS 3.22 writes itself (renderer-v2 with symbols whose properties are given
both as ``<Option>`` maps and as legacy ``<prop>`` pairs, so older and newer QGIS read them); the
PyQGIS test opens every style and checks renderer, classes and colours.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass

from collar.integrate import PART_COLOURS, PART_HR, PART_LR, PART_TRANSITION

QGIS_VERSION = "3.22.16-Białowieża"

#: A layer whose full extent would put more features than this on a screen gets a scale limit:
#: a 2 M-face HR layer took 51-59 s to draw at full extent in QGIS 3.22, ~10^5 faces take ~2 s.
MAX_FEATURES_ON_SCREEN = 200_000
#: Ground a screen shows at scale 1:1, m² (a 1600 x 1000 px map canvas at 96 dpi: 0.42 m x 0.26 m).
_SCREEN_AREA_M2 = 0.42 * 0.26

# QgsWkbTypes::GeometryType codes used by QML's layerGeometryType
GEOM_POINT, GEOM_LINE, GEOM_POLYGON = 0, 1, 2
#: layer_styles.type as QGIS 3.22 writes it (QgsWkbTypes::geometryDisplayString)
GEOMETRY_NAME = {GEOM_POINT: "Point", GEOM_LINE: "Line", GEOM_POLYGON: "Polygon"}

PART_NAMES = {PART_LR: "lr", PART_TRANSITION: "transition", PART_HR: "hr"}
PART_LABELS = {
    PART_LR: "LR terrain (zone B, unchanged)",
    PART_TRANSITION: "transition surface (zone C)",
    PART_HR: "HR object (zone A, unchanged)",
}
# viridis at 0, 1/4, 1/2, 3/4, 1 (the colour map of d_n.png), interpolated for the classes
_RAMP = [(68, 1, 84), (59, 82, 139), (33, 145, 140), (94, 201, 98), (253, 231, 37)]
_DIVERGING = [(33, 102, 172), (146, 197, 222), (247, 247, 247), (244, 165, 130), (178, 24, 43)]
BORDER_COLOURS = {"inner": (215, 48, 31), "outer": (90, 50, 150)}


@dataclass(frozen=True)
class Style:
    """One row of QGIS's layer_styles: a named style of a layer."""

    name: str
    qml: str
    default: bool
    description: str
    geometry: int


def min_scale(n_features: int, plan_area_m2: float) -> float | None:
    """The smallest scale denominator above which the layer is hidden, or None (no limit needed).

    Features on screen at scale 1:S ~ density · screen area · S²; the limit keeps that under
    :data:`MAX_FEATURES_ON_SCREEN`, rounded down to a round number.
    """
    if n_features <= MAX_FEATURES_ON_SCREEN or not plan_area_m2 > 0:
        return None
    density = n_features / plan_area_m2
    s = math.sqrt(MAX_FEATURES_ON_SCREEN / (density * _SCREEN_AREA_M2))
    magnitude = 10 ** math.floor(math.log10(s))
    return float(math.floor(s / magnitude) * magnitude)


# -- symbols -------------------------------------------------------------------------------
def _rgba(rgb: Sequence[int], alpha: int = 255) -> str:
    return f"{int(rgb[0])},{int(rgb[1])},{int(rgb[2])},{alpha}"


def _darker(rgb: Sequence[int], f: float = 0.7) -> tuple[int, int, int]:
    return (int(rgb[0] * f), int(rgb[1] * f), int(rgb[2] * f))


def _symbol_layer(parent: ET.Element, cls: str, props: dict[str, str]) -> None:
    layer = ET.SubElement(parent, "layer", {"class": cls, "pass": "0", "locked": "0", "enabled": "1"})
    opts = ET.SubElement(layer, "Option", {"type": "Map"})
    for k, v in props.items():
        ET.SubElement(opts, "Option", {"name": k, "type": "QString", "value": v})
    for k, v in props.items():
        ET.SubElement(layer, "prop", {"k": k, "v": v})


def _symbol(name: str, geometry: int, rgb: Sequence[int], *, width: float = 0.0, dashed: bool = False) -> ET.Element:
    kind = {GEOM_POINT: "marker", GEOM_LINE: "line", GEOM_POLYGON: "fill"}[geometry]
    sym = ET.Element("symbol", {"type": kind, "name": name, "alpha": "1", "clip_to_extent": "1", "force_rhr": "0"})
    if geometry == GEOM_POLYGON:
        # a hairline in a darker shade: triangles stay visible without hiding the fill colour
        _symbol_layer(sym, "SimpleFill", {
            "color": _rgba(rgb), "style": "solid", "outline_color": _rgba(_darker(rgb)), "outline_style": "solid",
            "outline_width": f"{width or 0.05:g}", "outline_width_unit": "MM", "joinstyle": "bevel"})
    elif geometry == GEOM_LINE:
        _symbol_layer(sym, "SimpleLine", {
            "line_color": _rgba(rgb), "line_width": f"{width or 0.6:g}", "line_width_unit": "MM",
            "line_style": "dash" if dashed else "solid", "capstyle": "round", "joinstyle": "round"})
    else:
        _symbol_layer(sym, "SimpleMarker", {
            "name": "circle", "color": _rgba(rgb), "outline_color": _rgba(_darker(rgb, 0.5)), "outline_style": "solid",
            "outline_width": "0", "outline_width_unit": "MM", "size": f"{width or 1.2:g}", "size_unit": "MM"})
    return sym


# -- renderers -----------------------------------------------------------------------------
def _single(geometry: int, rgb: Sequence[int], **kw: object) -> ET.Element:
    r = ET.Element("renderer-v2", {"type": "singleSymbol", "symbollevels": "0", "forceraster": "0", "enableorderby": "0"})
    ET.SubElement(r, "symbols").append(_symbol("0", geometry, rgb, **kw))  # type: ignore[arg-type]
    return r


def _categorized(attr: str, geometry: int, classes: list[tuple[str, str, Sequence[int], dict]]) -> ET.Element:
    """classes: (value, legend label, rgb, symbol keywords)."""
    r = ET.Element("renderer-v2", {"type": "categorizedSymbol", "attr": attr, "symbollevels": "0",
                                   "forceraster": "0", "enableorderby": "0"})
    cats = ET.SubElement(r, "categories")
    syms = ET.SubElement(r, "symbols")
    for i, (value, label, rgb, kw) in enumerate(classes):
        ET.SubElement(cats, "category", {"render": "true", "symbol": str(i), "value": value, "label": label})
        syms.append(_symbol(str(i), geometry, rgb, **kw))
    return r


def _ramp(colours: list[tuple[int, int, int]], t: float) -> tuple[int, int, int]:
    x = min(max(t, 0.0), 1.0) * (len(colours) - 1)
    i = min(int(x), len(colours) - 2)
    f = x - i
    a, b = colours[i], colours[i + 1]
    return (round(a[0] + f * (b[0] - a[0])), round(a[1] + f * (b[1] - a[1])), round(a[2] + f * (b[2] - a[2])))


def _graduated(attr: str, geometry: int, bounds: list[float], labels: list[str], colours: list[tuple[int, int, int]]) -> ET.Element:
    r = ET.Element("renderer-v2", {"type": "graduatedSymbol", "attr": attr, "graduatedMethod": "GraduatedColor",
                                   "symbollevels": "0", "forceraster": "0", "enableorderby": "0"})
    ranges = ET.SubElement(r, "ranges")
    syms = ET.SubElement(r, "symbols")
    n = len(bounds) - 1
    for i in range(n):
        ET.SubElement(ranges, "range", {"render": "true", "symbol": str(i), "lower": repr(bounds[i]),
                                        "upper": repr(bounds[i + 1]), "label": labels[i]})
        syms.append(_symbol(str(i), geometry, _ramp(colours, i / max(n - 1, 1))))
    ET.SubElement(r, "mode", {"name": "equal"})
    return r


def _unit_classes(lo_meaning: str, hi_meaning: str, n: int = 5) -> tuple[list[float], list[str]]:
    bounds = [i / n for i in range(n + 1)]
    labels = [f"{bounds[i]:.1f} – {bounds[i + 1]:.1f}" for i in range(n)]
    labels[0] += f"   (0 = {lo_meaning})"
    labels[-1] += f"   (1 = {hi_meaning})"
    return bounds, labels


def d_n_renderer(geometry: int) -> ET.Element:
    b, lab = _unit_classes("outer border, LR terrain", "inner border, HR object")
    return _graduated("d_n", geometry, b, lab, _RAMP)


def lambda_renderer(geometry: int) -> ET.Element:
    b, lab = _unit_classes("LR height", "HR height")
    return _graduated("lambda", geometry, b, lab, _RAMP)


def eps_renderer(geometry: int, eps_max: float, n: int = 5) -> ET.Element:
    bounds = [eps_max * i / n for i in range(n + 1)]
    labels = [f"{bounds[i]:.3f} – {bounds[i + 1]:.3f} m" for i in range(n)]
    labels[0] += "   (0 = kept exactly, at the inner border)"
    labels[-1] += f"   (ε_max = {eps_max:.3f} m, at the outer border)"
    return _graduated("eps", geometry, bounds, labels, _RAMP[::-1])


def dz_renderer(geometry: int, dz_absmax: float, n: int = 5) -> ET.Element:
    m = dz_absmax if dz_absmax > 0 else 1.0
    bounds = [-m + 2 * m * i / n for i in range(n + 1)]
    labels = [f"{bounds[i]:+.3f} – {bounds[i + 1]:+.3f} m" for i in range(n)]
    labels[0] += "   (HR collar below the LR terrain)"
    labels[n // 2] += "   (0 = HR collar on the LR terrain)"
    labels[-1] += "   (HR collar above the LR terrain)"
    return _graduated("dz", geometry, bounds, labels, _DIVERGING)


def part_renderer() -> ET.Element:
    return _categorized("part", GEOM_POLYGON, [
        (PART_NAMES[p], PART_LABELS[p], tuple(int(c) for c in PART_COLOURS[p]), {}) for p in (PART_LR, PART_TRANSITION, PART_HR)])


def border_renderer() -> ET.Element:
    return _categorized("role", GEOM_LINE, [
        ("inner", "inner border (object outline)", BORDER_COLOURS["inner"], {"width": 0.8}),
        ("outer", "outer border (collar limit)", BORDER_COLOURS["outer"], {"width": 0.6, "dashed": True}),
    ])


def qml(renderer: ET.Element, geometry: int, *, max_scale_denominator: float | None = None) -> str:
    """A complete QML document around one renderer."""
    root = ET.Element("qgis", {
        "version": QGIS_VERSION, "styleCategories": "AllStyleCategories",
        "hasScaleBasedVisibilityFlag": "1" if max_scale_denominator else "0",
        "minScale": f"{max_scale_denominator:g}" if max_scale_denominator else "100000000", "maxScale": "0"})
    root.append(renderer)
    ET.SubElement(root, "blendMode").text = "0"
    ET.SubElement(root, "featureBlendMode").text = "0"
    ET.SubElement(root, "layerOpacity").text = "1"
    ET.SubElement(root, "layerGeometryType").text = str(geometry)
    return "<!DOCTYPE qgis PUBLIC 'http://mrcc.com/qgis.dtd' 'SYSTEM'>\n" + ET.tostring(root, encoding="unicode")


# -- styles per layer kind -----------------------------------------------------------------
@dataclass(frozen=True)
class LayerFacts:
    """What a layer's styles depend on."""

    kind: str  # hr_faces, lr_faces, points, borders, integrated, transition_faces, transition_points
    n_features: int
    plan_area_m2: float
    eps_max: float | None = None
    dz_absmax: float | None = None


def styles_for(facts: LayerFacts) -> list[Style]:
    """The styles of one layer, the default first."""
    limit = min_scale(facts.n_features, facts.plan_area_m2)

    def style(name: str, renderer: ET.Element, geometry: int, description: str, default: bool = False) -> Style:
        return Style(name, qml(renderer, geometry, max_scale_denominator=limit), default, description, geometry)

    k = facts.kind
    if k == "integrated":
        return [style("collar parts", part_renderer(), GEOM_POLYGON,
                      "the paper's colours: LR terrain green, transition blue, HR object yellow", True)]
    if k in ("hr_faces", "lr_faces"):
        part = PART_HR if k == "hr_faces" else PART_LR
        return [style("collar " + PART_NAMES[part], _single(GEOM_POLYGON, tuple(int(c) for c in PART_COLOURS[part])),
                      GEOM_POLYGON, f"{PART_LABELS[part]} in the paper's colour", True)]
    if k == "points":
        return [style("collar vertices", _single(GEOM_POINT, (60, 60, 60), width=0.6), GEOM_POINT, "model vertices", True)]
    if k == "borders":
        return [style("collar borders", border_renderer(), GEOM_LINE, "inner border red, outer border purple dashed", True)]
    if k in ("transition_faces", "transition_points"):
        g = GEOM_POLYGON if k == "transition_faces" else GEOM_POINT
        out = [style("d_n", d_n_renderer(g), g, "normalised distance d_n: 0 at the outer border (LR), 1 at the inner border (HR)", True),
               style("lambda", lambda_renderer(g), g, "blend weight λ: 0 = LR height, 1 = HR height")]
        if facts.eps_max:
            out.append(style("eps", eps_renderer(g, facts.eps_max), g, "simplification bound ε: 0 at the inner border, ε_max at the outer"))
        if facts.dz_absmax is not None:
            out.append(style("dz", dz_renderer(g, facts.dz_absmax), g, "Δz = z_high − z_low: HR collar above (+) or below (−) the LR terrain"))
        return out
    raise ValueError(f"unknown layer kind {k!r}")
