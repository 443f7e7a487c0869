"""Run by Debian's /usr/bin/python3 (PyQGIS does not import in the project's venv), headless:
open collar's layers the ways a QGIS user does and print what QGIS saw as JSON on stdout.

    QT_QPA_PLATFORM=offscreen /usr/bin/python3 qgis_check.py spec.json

spec: {"project": .qgz, "png": where to render it, "connection": {host, port, dbname, user},
       "browse": [[schema, table], ...] layers to add from the browser, "gpkg": GeoPackage or null}
The test (tests/gis/test_qgis_gdal.py) asserts on the output; this script only observes.
"""

import json
import os
import sys

from qgis.core import (
    Qgis,
    QgsApplication,
    QgsDataSourceUri,
    QgsMapRendererSequentialJob,
    QgsMapSettings,
    QgsProject,
    QgsProviderRegistry,
    QgsRectangle,
    QgsVectorLayer,
    QgsWkbTypes,
)
from qgis.PyQt.QtCore import QSize
from qgis.PyQt.QtGui import QColor

spec = json.load(open(sys.argv[1]))
QgsApplication.setPrefixPath("/usr", True)
app = QgsApplication([], False, spec["profile"])
app.initQgis()
log = []
QgsApplication.messageLog().messageReceived.connect(lambda msg, tag, level: log.append(f"{tag}: {msg}"))


def describe(layer):
    out = {"valid": layer.isValid(), "name": layer.name()}
    if not layer.isValid():
        out["error"] = layer.error().summary()
        return out
    r = layer.renderer()
    out.update({
        "crs": layer.crs().authid(),
        "wkb": QgsWkbTypes.displayString(layer.wkbType()),
        "has_z": QgsWkbTypes.hasZ(layer.wkbType()),
        "count": layer.featureCount(),
        "key": [layer.fields()[i].name() for i in layer.primaryKeyAttributes()],
        "renderer": r.type() if r else None,
        "attr": r.classAttribute() if r and hasattr(r, "classAttribute") else None,
        "scale_limited": layer.hasScaleBasedVisibility(),
        "styles": layer.styleManager().styles(),
        "field_comments": {f.name(): f.comment() for f in layer.fields()},
    })
    if r and r.type() == "categorizedSymbol":
        out["classes"] = [{"value": c.value(), "label": c.label(), "color": c.symbol().color().name()} for c in r.categories()]
    if r and r.type() == "graduatedSymbol":
        out["classes"] = [{"lower": g.lowerValue(), "upper": g.upperValue(), "label": g.label(),
                           "color": g.symbol().color().name()} for g in r.ranges()]
    return out


result = {"qgis": Qgis.QGIS_VERSION}

# 1. the generated project
project = QgsProject.instance()
result["project_read"] = project.read(spec["project"])
result["project_crs"] = project.crs().authid()
result["project_layers"] = [describe(lyr) for lyr in project.layerTreeRoot().layerOrder()]
visible = project.layerTreeRoot().checkedLayers()
result["visible"] = [lyr.name() for lyr in visible]

# 2. a render of what the project shows, around the transition surface
faces = [lyr for lyr in project.mapLayers().values() if lyr.name().endswith("transition faces")][0]
ext = QgsRectangle(faces.extent())
ext.scale(1.3)
settings = QgsMapSettings()
settings.setLayers(visible)
settings.setDestinationCrs(project.crs())
settings.setOutputSize(QSize(800, 800))
settings.setExtent(ext)
settings.setBackgroundColor(QColor(255, 255, 255))
job = QgsMapRendererSequentialJob(settings)
job.start()
job.waitForFinished()
result["render_saved"] = job.renderedImage().save(spec["png"], "PNG")
result["render_errors"] = [e.message for e in job.errors()]

# 3. the browser: a saved connection, its schemas, the layer items a user double-clicks
md = QgsProviderRegistry.instance().providerMetadata("postgres")
c = spec["connection"]
uri = QgsDataSourceUri()
uri.setConnection(c["host"], str(c["port"]), c["dbname"], c["user"], "")
md.saveConnection(md.createConnection(uri.uri(), {"saveUsername": True}), "collar")
root = QgsApplication.dataItemProviderRegistry().provider("PostGIS").createDataItem("", None)
items = {}
for conn_item in root.createChildren():
    if conn_item.name() != "collar":
        continue
    for schema_item in conn_item.createChildren():
        for layer_item in schema_item.createChildren():
            items[(schema_item.name(), layer_item.name())] = layer_item
result["browser"] = {}
for schema, table in spec["browse"]:
    item = items.get((schema, table))
    if item is None:
        result["browser"][f"{schema}.{table}"] = {"valid": False, "error": "not listed in the browser"}
        continue
    layer = QgsVectorLayer(item.uri(), table, "postgres")  # loads the default style from layer_styles
    result["browser"][f"{schema}.{table}"] = {**describe(layer), "uri": item.uri()}

# 4. the GeoPackage ogr2ogr wrote
if spec.get("gpkg"):
    result["gpkg"] = {}
    for table in spec["gpkg_layers"]:
        layer = QgsVectorLayer(f"{spec['gpkg']}|layername={table}", table, "ogr")
        result["gpkg"][table] = describe(layer)

result["log"] = [m for m in log if "PostGIS" in m or "OGR" in m][:20]
print(json.dumps(result), flush=True)
# QGIS 3.22 can crash in its own teardown (exitQgis, Qt object destruction) once the work is
# done; the result is out, so leave without it
os._exit(0)
