"""Wrong joint optima of close pairs: ln L of the MAP against ln L at the true parameters.

Run with the repository's ``.venv`` interpreter::

    .venv/bin/python benchmarks/pair_optima.py 150 1 build/pairs.json   # pairs, seed, output

The pairs of ``pull_calibration.py`` (GalSim, 0.5-1.0" apart, one exposure, unit noise),
measured jointly by MAP (``map_only``). Per member: |e - e_true|, and the group's joint
ln L at the MAP and at the true parameters (true ellipticity, r_e, position, and the drawn
disc and bulge fluxes) on the same stamp. A MAP far below the truth (more than a few units
of ln L) is a wrong local optimum, not noise: the figure the group bulge-mode check was
measured with (benchmarks/README.md, "Neighbours against isolated objects"). Prints the
counts and the outliers (|de| > 0.3 or pull > 8) as JSON lines; writes every member to the
output JSON.
"""
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import pull_calibration as pc  # noqa: E402

pc.MODES = ("map",)

def case(k):
    """Draw pair `k` as pull_calibration.measure_case does, measure it, one dict per member."""
    w = pc._WORKER
    galsim, lensmc = w["galsim"], w["lensmc"]
    rng = np.random.default_rng([w["seed"], 1, k])
    shapes = [pc.draw_shape(rng) for _ in range(2)]
    shift = rng.uniform(-0.5, 0.5, 2) * pc.PIXEL_SCALE
    sep = rng.uniform(*pc.PAIR_SEPARATION)
    phi = rng.uniform(0.0, 2.0 * math.pi)
    half = 0.5 * sep * np.array([math.cos(phi), math.sin(phi)])
    offsets = [shift + half, shift - half]
    span = max(18.0 * s[0] / pc.PIXEL_SCALE + 2.0 * np.abs(o).max() / pc.PIXEL_SCALE
               for s, o in zip(shapes, offsets))
    size = pc.stamp_for(max(span, 64.0))
    image = np.zeros((size, size)); truth = []
    for (re, bt, snr, e, g), off in zip(shapes, offsets):
        profile = galsim.Convolve(pc.galsim_profile(galsim, re, bt, e, g), w["psf"])
        one = galsim.ImageD(size, size, scale=pc.PIXEL_SCALE)
        profile.drawImage(one, method="auto", offset=(off[0] / pc.PIXEL_SCALE, off[1] / pc.PIXEL_SCALE))
        unit = one.array
        flux = snr * pc.SIGMA / math.sqrt(float(np.sum(unit ** 2)))
        image += flux * unit
        et = (e + g) / (1 + np.conj(g) * e)
        x = size / 2 - 0.5 + off[0] / pc.PIXEL_SCALE; y = size / 2 - 0.5 + off[1] / pc.PIXEL_SCALE
        a = abs(e)
        truth.append(dict(e1=et.real, e2=et.imag, re=re, bt=bt, snr=snr, flux=flux * float(unit.sum()), x=x, y=y))
    image += rng.normal(0.0, pc.SIGMA, image.shape)
    weight = np.full_like(image, 1.0 / pc.SIGMA ** 2)
    ids = [2 * k + 1, 2 * k + 2]
    ex = lensmc.Exposure(image, weight, w["convolvers"][size], pc.JACOBIAN, [(t["x"], t["y"]) for t in truth])
    t0 = time.process_time()
    res = lensmc.measure_group([ex], ids, w["bank"], w["configs"]["map"])
    cpu = time.process_time() - t0
    from lensmc import _core
    L = _core.Likelihood(w["bank"]._core, [ex._core], w["configs"]["map"].prior)
    def joint(params, fluxes):
        return L.joint([_core.GalaxyParams(*map(float, p)) for p in params], [float(f) for f in np.ravel(fluxes)])
    fitp = [list(r["map"][:5]) for r in res]; fitf = [list(r["map"][5:7]) for r in res]
    tp = [[t["e1"], t["e2"], t["re"], 0.0, 0.0] for t in truth]
    tf = [[t["flux"] * (1 - t["bt"]), t["flux"] * t["bt"]] for t in truth]
    out = []
    for j, (t, r) in enumerate(zip(truth, res)):
        de = math.hypot(r["e1"] - t["e1"], r["e2"] - t["e2"])
        out.append(dict(case=k, j=j, sep=sep, de=de, snr=t["snr"], re=t["re"], bt=t["bt"],
                        e_true=[t["e1"], t["e2"]], e_fit=[r["e1"], r["e2"]], re_fit=r["re"],
                        flux_true=t["flux"], flux_fit=r["flux"], flags=int(r["flags"]),
                        var=float(r["e_var"]), lnl_fit=joint(fitp, fitf), lnl_true=joint(tp, tf),
                        other_snr=truth[1 - j]["snr"], cpu=cpu, calls=int(r["likelihood_calls"])))
    return out

if __name__ == "__main__":
    n = int(sys.argv[1])
    seed = int(sys.argv[2]) if len(sys.argv) > 2 else 1
    pc.init_worker(seed, 0)
    rows = []
    for k in range(n):
        rows += case(k)
    de = np.array([r["de"] for r in rows]); var = np.array([r["var"] for r in rows])
    bad = [r for r in rows if r["de"] > 0.3]
    pulls = de / np.sqrt(np.where(var > 0, var, np.nan))
    below = sum(1 for r in rows[::2] if r["lnl_true"] - r["lnl_fit"] > 5)
    print(f"pairs {n}: members {len(rows)}, rms {np.sqrt(np.mean(de**2 / 2)):.4f}, "
          f"off>0.3: {len(bad)}, pull>8: {int(np.sum(pulls > 8))}, "
          f"pairs with ln L(MAP) < ln L(truth) - 5: {below}, "
          f"cpu/pair {np.mean([r['cpu'] for r in rows]):.3f}")
    for r in bad + [r for r, p in zip(rows, pulls) if p > 8 and r["de"] <= 0.3]:
        print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()}))
    out = Path(sys.argv[3]) if len(sys.argv) > 3 else pc.BUILD / f"pair_optima_{n}_{seed}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows))
