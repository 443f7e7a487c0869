"""Test and benchmark support for collar: case builders, an independent step-4 checker, helpers.

Not part of the ``collar`` distribution (a user's installation has no use for it): the dev
virtualenv installs it editable from ``testing/`` (``make venv``), and pytest also finds it
through ``pythonpath`` in ``pyproject.toml``. Tests and ``bench/`` import it by name, with no
``sys.path`` edits.

Modules
-------
dem        DEM grids of the shared data (``.npz``) and sampling them.
cases      HR/LR/borders cases built from a DEM (:func:`cases.make_case`), written like a user's files.
scan       a case whose HR object is a real range scan set onto a DEM.
bundled    (re)building the committed Minnesota fixture of ``collar/samples/minnesota``.
synthetic  small analytic collar cases for unit tests (no database, no shared data).
checker    the exact overlay error of step 4, sharing no code with ``collar.simplify``.
pipeline   putting a case through the database and the worker, as a user does.
shared     locating the shared real data, skipping with a message where it is absent.
"""
