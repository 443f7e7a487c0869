"""collar: embed a high-resolution mesh into a terrain TIN with a transition surface.

The method is Agugiaro & Kolbe (2012). The four steps of the paper live in
``collar.select`` (SQL, step 1), ``collar.triangulate`` (step 2),
``collar.blend`` (step 3) and ``collar.simplify`` (step 4).
"""

__version__ = "0.1.0"
