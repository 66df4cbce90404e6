"""The foundation shared by the solver and the analysis: code units
(:mod:`~clustertrace.core.units`), error types (:mod:`~clustertrace.core.errors`)
and the snapshot model (:mod:`~clustertrace.core.snapshot`).

Nothing here imports the rest of clustertrace or refsolver; both build on it
(docs/architecture.md).  The file formats, ours included, are the next layer
up, :mod:`clustertrace.io`.
"""
