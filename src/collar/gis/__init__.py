"""GIS clients: QGIS styles (QML) and projects for collar's layers, written without QGIS itself.

Pure Python (xml.etree); the database side (which layers exist, writing ``public.layer_styles``)
is :mod:`collar.db.layers`.
"""
