"""`offbench sweep`: a protocol file's cells, run by a backend, written by one driver.

Layers: :mod:`protocol` (the TOML file into cells), :mod:`cells` (a cell, run anywhere,
and the driver's write-back), :mod:`backend` (what a backend implements), :mod:`local`
(worker processes here), :mod:`driver` (queue, retries, dry-run plan), :mod:`view`.
It sits above ``offbench.train`` and below ``offbench.report``; the CLI builds tables.
"""
