#!/usr/bin/env python3
"""Independent peer for `northbench allan` (tests/allan.rs).

`sim`: an RLG north-finder simulator written apart from northbench's: a table turning at a
constant rate, the gyro's angle as the exact integral of the table rate x sin(theta), the
vertical Earth rate, the horizontal Earth term and a bias, plus white rate noise (ARW); a
pulse counter of weight Q with a random phase. It writes a session folder in northbench's
documented format (session.toml, samples.csv) and, beside it, the true residual angle
increments (the counts x Q minus the true table, Earth and bias terms) as a .npy file.

`adev`: the overlapping Allan deviation of that true residual rate by the `allantools`
package (not northbench's code), at the taus given, in deg/h, printed as JSON.
"""
import argparse, json, math, sys
import numpy as np

EARTH_RATE = 7.2921151467e-5  # rad/s
RAD_PER_ARCSEC = math.pi / 180 / 3600


def sim(a):
    rng = np.random.default_rng(a.seed)
    dt = 1.0 / a.rate_hz
    n = int(round(a.seconds * a.rate_hz))
    t = np.arange(n + 1) * dt
    alpha = math.radians(12.5) + math.radians(a.rate_dps) * t
    lat, th, phi = (math.radians(v) for v in (a.latitude_deg, a.theta_deg, a.azimuth_deg))
    q = a.q_arcsec * RAD_PER_ARCSEC
    dalpha = np.diff(alpha)
    eta = 0.5 * (alpha[1:] + alpha[:-1])
    # Exact integral of cos(alpha(t) + phi) over each interval at constant rate.
    earth = EARTH_RATE * math.cos(lat) * math.cos(th) * dt * np.sinc(dalpha / 2 / math.pi) * np.cos(eta + phi)
    vertical = EARTH_RATE * math.sin(lat) * math.sin(th) * dt
    table = dalpha * math.sin(th)
    bias = math.radians(a.bias_deg_per_h) / 3600 * dt
    walk = math.radians(a.arw_deg_per_sqrt_h) / 60 * math.sqrt(dt) * rng.standard_normal(n)
    dg = table + vertical + earth + bias + walk
    g = np.concatenate([[0.0], np.cumsum(dg)]) + rng.uniform() * q
    pulses = np.floor(g / q).astype(np.int64)
    counts = np.concatenate([[0], np.diff(pulses)])
    residual = counts[1:] * q - table - vertical - earth - bias
    out = a.out
    import os
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "session.toml"), "w") as f:
        f.write(
            "# written by tests/peers/allan_peer.py (an independent simulator)\n"
            f"[site]\nlatitude_deg = {a.latitude_deg}\nreference_azimuth_deg = {a.azimuth_deg}\n\n"
            f"[rlg]\nscale_factor_arcsec_per_pulse = {a.q_arcsec}\nsensitive_axis_elevation_deg = {a.theta_deg}\n"
            "axis_azimuth_offset_deg = 0.0\ncounter_width_bits = 32\n\n"
            f"[sampling]\nperiod_s = {dt}\n"
        )
    deg = np.degrees(alpha)
    with open(os.path.join(out, "samples.csv"), "w") as f:
        f.write("t_s,angle_deg,counts\n")
        step = 200_000
        for i in range(0, n + 1, step):
            j = min(n + 1, i + step)
            f.write("".join(
                f"{ti:.6f},{ai:.12f},{ci}\n" for ti, ai, ci in zip(t[i:j].tolist(), deg[i:j].tolist(), counts[i:j].tolist())
            ))
    np.save(a.truth, residual)


def adev(a):
    import allantools
    residual = np.load(a.truth)
    rate = residual * a.rate_hz  # rad/s per sample
    taus = np.array(json.loads(sys.stdin.read()))
    t, dev, _, n = allantools.oadev(rate, rate=a.rate_hz, data_type="freq", taus=taus)
    print(json.dumps({"tau_s": list(map(float, t)), "adev_deg_per_h": [float(math.degrees(d) * 3600) for d in dev], "n": list(map(int, n))}))


p = argparse.ArgumentParser()
p.add_argument("mode", choices=["sim", "adev"])
p.add_argument("--out")
p.add_argument("--truth", required=True)
p.add_argument("--seconds", type=float, default=3600.0)
p.add_argument("--rate-hz", type=float, default=1000.0)
p.add_argument("--seed", type=int, default=1)
p.add_argument("--arw-deg-per-sqrt-h", type=float, default=0.003)
p.add_argument("--q-arcsec", type=float, default=0.466)
p.add_argument("--rate-dps", type=float, default=10.0)
p.add_argument("--bias-deg-per-h", type=float, default=0.5)
p.add_argument("--latitude-deg", type=float, default=28.2)
p.add_argument("--theta-deg", type=float, default=30.0)
p.add_argument("--azimuth-deg", type=float, default=226.54)
a = p.parse_args()
sim(a) if a.mode == "sim" else adev(a)
