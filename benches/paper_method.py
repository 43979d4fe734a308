#!/usr/bin/env python3
"""The paper's north-finding method (eqs. 5-7) on a northbench session, in numpy.

A peer for whole-process timing (benches/solve_vs_numpy.py): it reads the session the way a
one-page analysis script would (tomllib for session.toml, numpy.loadtxt for samples.csv) and
fits Y = counts*Q - dalpha*sin(theta) - w_ie*sin(L)*sin(theta)*dt on [cos eta, -sin eta].

    python3 benches/paper_method.py SESSION_DIR   # prints the azimuth, degrees
"""
import math
import sys
import tomllib

import numpy as np

OMEGA_IE = 7.292115e-5  # rad/s
RAD_PER_ARCSEC = math.pi / 648000.0


def azimuth_deg(session_dir):
    with open(f"{session_dir}/session.toml", "rb") as f:
        meta = tomllib.load(f)
    lat = math.radians(meta["site"]["latitude_deg"])
    theta = math.radians(meta["rlg"]["sensitive_axis_elevation_deg"])
    q = meta["rlg"]["scale_factor_arcsec_per_pulse"] * RAD_PER_ARCSEC
    t, a, c = np.loadtxt(f"{session_dir}/samples.csv", delimiter=",", skiprows=1, unpack=True)
    a = np.unwrap(np.radians(a))
    dt, da = np.diff(t), np.diff(a)
    y = c[1:] * q - da * math.sin(theta) - OMEGA_IE * math.sin(lat) * math.sin(theta) * dt
    eta = (a[1:] + a[:-1]) / 2.0
    h = np.column_stack([np.cos(eta), -np.sin(eta)])
    x, *_ = np.linalg.lstsq(h, y, rcond=None)
    return math.degrees(math.atan2(x[1], x[0])) % 360.0


if __name__ == "__main__":
    for d in sys.argv[1:]:
        print(f"{azimuth_deg(d):.6f}")
