"""Selection bias of weight cuts, re-analysed from an accuracy run's per-object table.

    .venv/bin/python benchmarks/accuracy_run.py --n 8000 --map-only --seed 3 --json run.json
    .venv/bin/python benchmarks/selection_cuts.py run.npz --snr 5 10

For the MAP mode of the run, the shear-weighted bias fit (``shear_bias``) and its split
(``bias_split``) into measurement (ε̂ − ε_true on g) and selection (ε_true of the objects with
weight > 0 on g) terms, for weights w = 1/(C_ε + 0.3²) with:

* no cut;
* the former star/galaxy cut on the fitted semi-major axis, RE > 0.15" (recomputed here);
* the engine's SHEAR_WEIGHT as run (cut on RE_CIRC = RE sqrt((1-|e|)/(1+|e|)) and the
  zero weight of MASKED_CORE, FLUX_EXTRAPOLATED, NOISE_MISMATCH and LOW_SNR);
* no size cut but a cut on the measured SNR at each ``--snr`` threshold.

Errors: the fits' own over clone sets (``groups=clone_set``), and in brackets a jackknife
over 50 blocks of whole galaxies. The fits' errors count each clone set's mean intrinsic
ellipticity left over by a partial selection as scatter, but in the slope on g it cancels
between the +g and -g sets of a galaxy to the extent that both sets lose the same clones
(exactly with ``--shared-noise`` and a shear-invariant cut); the jackknife sees that. A
markdown table on stdout; m in units of 1e-3.
"""

import argparse

import numpy as np

from lensmc import MeasureConfig
from lensmc.calibration import bias_split, shear_bias

OLD_CUT = 0.15  # arcsec, the former cut on the semi-major RE
BLOCKS = 50


def estimates(e, e_true, g, w, groups):
    """(m, m1, m2, measurement m1, m2, selection m1, m2) and the fits' errors."""
    b = shear_bias(e, g, w, groups=groups)
    s = bias_split(e, e_true, g, w, groups=groups)
    parts = [(b, "m"), (b, "m1"), (b, "m2"), (s.measurement, "m1"), (s.measurement, "m2"),
             (s.selection, "m1"), (s.selection, "m2")]
    return (np.array([getattr(x, k) for x, k in parts]),
            np.array([getattr(x, k + "_err") for x, k in parts]))


def jackknife(e, e_true, g, w, groups, galaxy):
    """Jackknife errors of `estimates` over BLOCKS blocks of whole galaxies."""
    values = []
    for block in range(BLOCKS):
        keep = galaxy % BLOCKS != block
        values.append(estimates(e[keep], e_true[keep], g[keep], w[keep], groups[keep])[0])
    values = np.array(values)
    return np.sqrt((BLOCKS - 1) / BLOCKS * np.sum((values - values.mean(0)) ** 2, axis=0))


def weights(t, mode, snr_cuts):
    """{label: weight per object} of every weighting compared."""
    e = np.stack([t[f"{mode}_e1"], t[f"{mode}_e2"]], axis=1)
    ok = np.all(np.isfinite(e), axis=1)
    e_var, re, snr = t[f"{mode}_e_var"], t[f"{mode}_re"], t[f"{mode}_snr"]
    sigma = MeasureConfig().shape_noise
    base = np.where(ok & np.isfinite(e_var), 1.0 / (np.nan_to_num(e_var) + sigma ** 2), 0.0)
    out = {"no cut": base,
           f"former cut RE > {OLD_CUT:g}": base * (np.nan_to_num(re) > OLD_CUT),
           "SHEAR_WEIGHT (RE_CIRC cut, support flags)":
               np.where(ok, np.nan_to_num(t[f"{mode}_weight"]), 0.0)}
    for cut in snr_cuts:
        out[f"no size cut, SNR >= {cut:g}"] = base * (np.nan_to_num(snr) >= cut)
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("npz", help="per-object table written by accuracy_run.py")
    parser.add_argument("--mode", default="map", choices=("map", "mcmc"))
    parser.add_argument("--snr", type=float, nargs="*", default=[], help="SNR cuts")
    args = parser.parse_args()
    t = np.load(args.npz)
    mode = args.mode
    e = np.stack([t[f"{mode}_e1"], t[f"{mode}_e2"]], axis=1)
    e_true = np.stack([t["e1_true"], t["e2_true"]], axis=1)
    g = np.stack([t["g1"], t["g2"]], axis=1)
    groups = t["clone_set"]
    e = np.where(np.all(np.isfinite(e), axis=1)[:, None], e, 0.0)  # weight 0 there

    print(f"{len(e)} objects, mode {mode}; m in 1e-3, errors: fit [jackknife]\n")
    print("| weights | kept | m | m1 | m2 | measurement m1 | measurement m2 | selection m1 "
          "| selection m2 |")
    print("|---|---|---|---|---|---|---|---|---|")
    for label, w in weights(t, mode, args.snr).items():
        value, error = estimates(e, e_true, g, w, groups)
        jack = jackknife(e, e_true, g, w, groups, t["galaxy"])
        cells = " | ".join(f"{v * 1e3:+.2f} ± {s * 1e3:.2f} [{j * 1e3:.2f}]"
                           for v, s, j in zip(value, error, jack))
        print(f"| {label} | {np.mean(w > 0):.3f} | {cells} |")


if __name__ == "__main__":
    main()
