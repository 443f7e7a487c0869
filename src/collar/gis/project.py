"""A QGIS project (.qgz) for one run, written as the XML QGIS 3.22 reads, without QGIS installed.

Layers (top to bottom): the run's borders, transition vertices (off), transition faces (off),
the integrated model (on), the HR and LR models' faces (off); each with the styles stored in
``public.layer_styles`` (the default one current, the others in the layer's style manager), the
model's CRS and an explicit key, so nothing prompts. The map opens on the transition surface.
"""

from __future__ import annotations

import uuid
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path

from collar.gis.styles import QGIS_VERSION

_GEOMETRY_OF_WKB = {"PointZ": "Point", "LineStringZ": "Line", "PolygonZ": "Polygon"}


@dataclass(frozen=True)
class ProjectLayer:
    layer_id: str
    title: str
    datasource: str
    wkb_type: str
    visible: bool
    extent: tuple[float, float, float, float] | None
    styles: tuple[tuple[str, str], ...]  # (style name, QML), the current one first


def postgres_uri(conninfo: dict[str, str], schema: str, table: str, *, srid: int, wkb_type: str) -> str:
    """A QGIS postgres-provider data source with the key, SRID and type given (no guessing, no prompts).

    A password is never written into the project: QGIS then takes it from ~/.pgpass, the
    service file or asks once.
    """
    parts = []
    for key in ("service", "dbname", "host", "port", "user", "sslmode"):
        if conninfo.get(key):
            parts.append(f"{key}='{conninfo[key]}'" if key != "host" else f"host={conninfo[key]}")
    parts += ["key='ogc_fid'", "checkPrimaryKeyUnicity='0'", f"srid={srid}", f"type={wkb_type}",
              f'table="{schema}"."{table}" (geom)']
    return " ".join(parts)


def layer_id(name: str) -> str:
    return f"{name}_{uuid.uuid5(uuid.NAMESPACE_URL, 'collar:' + name).hex}"


@dataclass(frozen=True)
class Crs:
    """A CRS as QGIS reads it from a project: QGIS takes the WKT (its authid only with QGIS's own
    internal srsid, which we cannot know), so the WKT comes from PostGIS's spatial_ref_sys."""

    srid: int
    wkt: str = ""
    proj4: str = ""
    description: str = ""


def _srs(parent: ET.Element, crs: Crs) -> None:
    srs = ET.SubElement(parent, "spatialrefsys")
    if crs.srid > 0:
        ET.SubElement(srs, "wkt").text = crs.wkt
        ET.SubElement(srs, "proj4").text = crs.proj4
        ET.SubElement(srs, "srid").text = str(crs.srid)
        ET.SubElement(srs, "authid").text = f"EPSG:{crs.srid}"
        ET.SubElement(srs, "description").text = crs.description


def _extent(parent: ET.Element, tag: str, e: tuple[float, float, float, float]) -> None:
    el = ET.SubElement(parent, tag)
    for k, v in zip(("xmin", "ymin", "xmax", "ymax"), e):
        ET.SubElement(el, k).text = repr(float(v))


def _maplayer(parent: ET.Element, lyr: ProjectLayer, crs: Crs) -> None:
    current = ET.fromstring(_strip_doctype(lyr.styles[0][1])) if lyr.styles else ET.Element("qgis")
    attrs = {"type": "vector", "geometry": _GEOMETRY_OF_WKB[lyr.wkb_type], "wkbType": lyr.wkb_type,
             "styleCategories": "AllStyleCategories", "readOnly": "0", "autoRefreshEnabled": "0",
             "labelsEnabled": "0", "simplifyDrawingHints": "1", "simplifyLocal": "1", "simplifyMaxScale": "1",
             "simplifyDrawingTol": "1", "simplifyAlgorithm": "0"}
    for k in ("hasScaleBasedVisibilityFlag", "minScale", "maxScale"):
        attrs[k] = current.get(k, {"hasScaleBasedVisibilityFlag": "0", "minScale": "100000000", "maxScale": "0"}[k])
    ml = ET.SubElement(parent, "maplayer", attrs)
    if lyr.extent:
        _extent(ml, "extent", lyr.extent)
    ET.SubElement(ml, "id").text = lyr.layer_id
    ET.SubElement(ml, "datasource").text = lyr.datasource
    ET.SubElement(ml, "layername").text = lyr.title
    _srs(ET.SubElement(ml, "srs"), crs)
    ET.SubElement(ml, "provider", {"encoding": "UTF-8"}).text = "postgres"
    manager = ET.SubElement(ml, "map-layer-style-manager", {"current": lyr.styles[0][0] if lyr.styles else "default"})
    for i, (name, text) in enumerate(lyr.styles):
        st = ET.SubElement(manager, "map-layer-style", {"name": name})
        if i:  # the current style is the layer's own renderer below; the others are kept whole
            st.append(ET.fromstring(_strip_doctype(text)))
    for child in current:  # renderer-v2, blendMode, layerOpacity, ...
        ml.append(child)


def _strip_doctype(qml: str) -> str:
    return qml.split("\n", 1)[1] if qml.startswith("<!DOCTYPE") else qml


def project_xml(title: str, crs: Crs, layers: list[ProjectLayer], view: tuple[float, float, float, float] | None) -> str:
    """The .qgs document; every layer is in the project's CRS (a run has one SRID)."""
    root = ET.Element("qgis", {"projectname": title, "version": QGIS_VERSION})
    ET.SubElement(root, "homePath", {"path": ""})
    ET.SubElement(root, "title").text = title
    _srs(ET.SubElement(root, "projectCrs"), crs)
    tree = ET.SubElement(root, "layer-tree-group")
    ET.SubElement(tree, "customproperties")
    for lyr in layers:
        node = ET.SubElement(tree, "layer-tree-layer", {
            "id": lyr.layer_id, "name": lyr.title, "source": lyr.datasource, "providerKey": "postgres",
            "checked": "Qt::Checked" if lyr.visible else "Qt::Unchecked", "expanded": "1" if lyr.visible else "0"})
        ET.SubElement(node, "customproperties")
    canvas = ET.SubElement(root, "mapcanvas", {"name": "theMapCanvas", "annotationsVisible": "1"})
    ET.SubElement(canvas, "units").text = "meters" if crs.srid > 0 else "unknown"
    if view:
        _extent(canvas, "extent", view)
    ET.SubElement(canvas, "rotation").text = "0"
    _srs(ET.SubElement(canvas, "destinationsrs"), crs)
    proj_layers = ET.SubElement(root, "projectlayers")
    for lyr in layers:
        _maplayer(proj_layers, lyr, crs)
    # QGIS reads projectCrs only with this property set
    props = ET.SubElement(ET.SubElement(root, "properties"), "SpatialRefSys")
    ET.SubElement(props, "ProjectionsEnabled", {"type": "int"}).text = "1" if crs.srid > 0 else "0"
    return "<!DOCTYPE qgis PUBLIC 'http://mrcc.com/qgis.dtd' 'SYSTEM'>\n" + ET.tostring(root, encoding="unicode")


def write_qgz(path: Path, xml: str) -> None:
    """A .qgz is a zip holding the .qgs of the same name; a .qgs path gets the XML as is."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".qgs":
        path.write_text(xml, encoding="utf-8")
        return
    tmp = path.with_name(path.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr(path.with_suffix(".qgs").name, xml)
    tmp.replace(path)
