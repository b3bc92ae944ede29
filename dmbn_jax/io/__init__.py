"""File and console utilities every layer shares: directory locks (``locks``), crash-safe writes
(``atomic``), file checksums (``checksums``) and loop progress lines (``progress``). Imports
nothing else of the project."""
