"""Fleet replay on Dask: thousands of logs, one result table, the same bytes as a single replay.

    estimator fleet replay INPUTS... --out-dir DIR [--scheduler ADDR] [--workers N] [--manifest FILE]

inputs.py (INPUTS and manifests -> jobs), settings.py (setup + its hash), storage.py (fsspec),
task.py (one log on a worker), summary.py (streamed statistics and accuracy), table.py (Parquet/CSV),
run.py (the Dask client), plot.py (the figure), cli.py (the subcommand). docs/fleet-replay.md.
Needs the extra `fleet` (dask, distributed, pyarrow, fsspec); nothing here is imported by the daemon.
"""
