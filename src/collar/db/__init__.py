"""Database layer: connections, the embedded cluster, migrations, bulk COPY, named queries.

Nothing here does geometry it need not; the geometry core never imports this package.
"""
