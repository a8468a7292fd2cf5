"""A Monte Carlo campaign on a Dask LocalCluster, streamed to Parquet (issue 16).

    target/wheel-venv/bin/python benches/python/campaign.py [--trials 1000000] [--chunk 10000]

Runs ``starcal.montecarlo(collect=False)`` (one cell: 0.05 px, 18 stars, radial3, one frame;
``--trials`` trials in pieces of ``--chunk``) on a ``LocalCluster`` of 2 worker processes of
one thread each, streaming every piece to a Parquet file in a temporary folder as it arrives.
Prints the wall time, the file's rows, row groups and size (read back with pyarrow), and the
peak resident memory of the client process and of each worker process (``ru_maxrss``), with
the same figures for a tenth of the trials to show that memory does not grow with them.
Not a test: the figures are for the README (they depend on the machine).
"""
import argparse
import os
import resource
import tempfile
import time

import pyarrow.parquet as pq
from dask.distributed import Client, LocalCluster

import starcal


def peak_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def campaign(client, trials, chunk, out):
    t = time.perf_counter()
    r = starcal.montecarlo(noise_px=[0.05], stars=[18], temps=[(0.0, 0.0)], models=["radial3"],
                           frames=1, trials=trials, seed=2017, client=client, chunk=chunk,
                           out=out, collect=False)
    wall = time.perf_counter() - t
    meta = pq.read_metadata(out)
    workers = client.run(peak_mb)
    return wall, r["trials"], meta.num_rows, meta.num_row_groups, os.path.getsize(out), workers


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=1_000_000)
    ap.add_argument("--chunk", type=int, default=10_000)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d, \
            LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                         dashboard_address=None) as cluster, Client(cluster) as client:
        for n in (a.trials // 10, a.trials):
            client.restart()  # fresh workers: each run's peaks are its own
            wall, trials, rows, groups, size, workers = campaign(
                client, n, a.chunk, os.path.join(d, f"campaign_{n}.parquet"))
            print(f"{n} trials: {wall:.1f} s wall ({1e6 * wall / n:.1f} us a trial), "
                  f"{rows} rows in {groups} row groups, {size / 1e6:.1f} MB; peak memory: "
                  f"client {peak_mb():.0f} MB, workers "
                  + ", ".join(f"{v:.0f}" for v in sorted(workers.values())) + " MB")
            assert trials == rows == n


if __name__ == "__main__":
    main()
