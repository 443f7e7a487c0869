"""collar: embed a high-resolution mesh into a terrain TIN with a transition surface.

The method is Agugiaro & Kolbe (2012); ``docs/design.md`` states the design the code relies on. The
paper's four steps live in ``sql/`` (step 1: zone C selection and the Δz projection, run by
``model.build_transition``), ``collar.triangulate`` (step 2), ``collar.blend`` (step 3) and
``collar.simplify`` with ``collar.epsilon`` (step 4); ``collar.transition`` chains steps 2–4 and
``collar.worker`` runs them for queued runs.
"""

__version__ = "0.1.0"
