"""The ``neurofeat`` command line (argument parsing and printing only) and its report documents.

Each command is a thin layer over a library function (:mod:`neurofeat.workflows` re-exports
them for notebooks); :mod:`neurofeat.app.reports` builds the documents the commands print.
"""
