"""The cost of one ``starcal.quest`` call from Python, 10 stars (timeit, minimum of 7 repeats).

    target/wheel-venv/bin/python benches/python/quest_call.py

Prints the call through the public API, the same through the native module, and an empty
Python call for scale; the Rust work of the same call is ``quest/10`` in
``cargo bench -p starcal-benches --bench core``.
"""
import timeit

import numpy as np

import starcal
from starcal import _starcal


def _stars():
    cam = starcal.Camera(2048, 2048, 1400.0, 1024.0, 1024.0, model="pinhole")
    sim = starcal.simulate(cam, n_frames=1, n_stars=10, mag_limit=7.0, noise_px=0.1, seed=7)
    body = cam.pixel_to_vector(np.stack([sim["x_px"], sim["y_px"]], axis=1))
    ra, dec = np.radians(sim["ra_deg"]), np.radians(sim["dec_deg"])
    inertial = np.stack([np.cos(ra) * np.cos(dec), np.sin(ra) * np.cos(dec), np.sin(dec)], axis=1)
    return body, inertial


def _us(f, n=200000):
    return min(timeit.repeat(f, number=n, repeat=7)) / n * 1e6


if __name__ == "__main__":
    b, v = _stars()
    print(f"starcal.quest          {_us(lambda: starcal.quest(b, v)):.3f} us")
    print(f"_starcal.quest         {_us(lambda: _starcal.quest(b, v, None)):.3f} us")
    print(f"an empty Python call   {_us(lambda: None):.3f} us")
