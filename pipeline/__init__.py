"""The layer that touches disk: file formats, orchestration of the stages, the command line.

Importing this package does no work and does not import rerun; the stages live in submodules
(``pipeline.io``, ``pipeline.calibrate``, ``pipeline.cli``).
"""
