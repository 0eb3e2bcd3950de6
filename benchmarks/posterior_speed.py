"""Posterior in fewer calls: the gradient pre-optimisation and the Laplace-importance sampler
against today's derivative-free optimiser and tempered MCMC, on matched-model stamps.

The galaxies are rendered with this library's own model (no GalSim: the model is exact, so
only the sampler and the optimiser are tested), one 48 px exposure each with a Gaussian PSF
and unit Gaussian noise, SNR about 8-100. Every galaxy is measured by

- ``reference``: the tempered MCMC, 10x the default burn-in and samples;
- ``tempered``: the default configuration (derivative-free optimiser, tempered MCMC);
- ``importance``: SLSQP pre-optimisation and SamplerKind.laplace_importance;
- ``importance_1stage``: the same with ``importance_adapt_stages = 0`` (the Laplace proposal
  alone, no second stage from the weighted moments);
- ``map`` / ``map_gradient`` / ``map_lbfgs``: the MAP alone, derivative-free, with SLSQP and
  with L-BFGS (the gradient ones take their Laplace covariance from 2n gradient calls).

Printed: per SNR bin, the pull rms (mean - reference mean) / reference sigma and the variance
ratio to the reference, for e1 and e2; likelihood calls and likelihood-equivalent calls
(value = 1, value + gradient = the measured cost ratio); ESS per second of e1 and e2; the MAP
agreement in reference sigma; the fallback counts.

Run: ``.venv/bin/python benchmarks/posterior_speed.py [--n 80] [--seed 1]`` (a few minutes).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import lensmc
from lensmc import PSFConvolver, TemplateBank, _core

STAMP = 48
PIXEL = 0.1


def gaussian_psf(size: int = 45, sigma: float = 2.3) -> np.ndarray:
    y, x = np.mgrid[:size, :size] - (size - 1) / 2
    psf = np.exp(-0.5 * (x**2 + y**2) / sigma**2)
    return psf / psf.sum()


def simulate(n: int, seed: int, bank: TemplateBank, convolver: PSFConvolver):
    """n one-galaxy likelihoods and their true SNR."""
    rng = np.random.default_rng(seed)
    jacobian = _core.Jacobian(PIXEL, 0.0, 0.0, PIXEL)
    out = []
    for _ in range(n):
        e = np.clip(rng.rayleigh(0.25), 0, 0.7)
        phi = rng.uniform(0, np.pi)
        params = _core.GalaxyParams(e * np.cos(2 * phi), e * np.sin(2 * phi),
                                    rng.uniform(0.2, 0.6), rng.uniform(-0.05, 0.05),
                                    rng.uniform(-0.05, 0.05))
        renderer = _core.GalaxyRenderer(bank._core, convolver._core, jacobian, 0.0, 0.0)
        disc, bulge = renderer.render(params)
        bf = rng.uniform(0.0, 0.4)
        model = (1 - bf) * disc + bf * bulge
        snr = float(np.exp(rng.uniform(np.log(8), np.log(100))))
        flux = snr / np.sqrt(np.sum(model**2))
        data = flux * model + rng.normal(size=model.shape)
        stamp = _core.ExposureStamp(data, np.ones_like(data), convolver._core, jacobian,
                                    [(STAMP / 2, STAMP / 2)])
        out.append((_core.Likelihood(bank._core, [stamp]), snr))
    return out


def gradient_cost_ratio(likelihood) -> float:
    """Seconds of marginal_gradient over seconds of marginal, at a typical point."""
    p = _core.GalaxyParams(0.1, -0.1, 0.35, 0.01, 0.0)
    def seconds(f, repeat=300):
        f()
        t = time.perf_counter()
        for _ in range(repeat):
            f()
        return time.perf_counter() - t
    return min(seconds(lambda: likelihood.marginal_gradient(p)) for _ in range(3)) / \
        min(seconds(lambda: likelihood.marginal(p)) for _ in range(3))


def configs() -> dict:
    reference = lensmc.MeasureConfig()
    reference.sampler.burn_in *= 10
    reference.sampler.samples *= 10
    reference.sampler.cool_steps *= 10
    reference.sampler.adapt_every *= 10
    tempered = lensmc.MeasureConfig()
    importance = lensmc.MeasureConfig()
    importance.optimiser.gradient_algorithm = _core.GradientAlgorithm.slsqp
    importance.sampler.kind = _core.SamplerKind.laplace_importance
    one_stage = lensmc.MeasureConfig()
    one_stage.optimiser.gradient_algorithm = _core.GradientAlgorithm.slsqp
    one_stage.sampler.kind = _core.SamplerKind.laplace_importance
    one_stage.sampler.importance_adapt_stages = 0
    fast = lensmc.MeasureConfig()
    fast.map_only = True
    fast_gradient = lensmc.MeasureConfig()
    fast_gradient.map_only = True
    fast_gradient.optimiser.gradient_algorithm = _core.GradientAlgorithm.slsqp
    fast_lbfgs = lensmc.MeasureConfig()
    fast_lbfgs.map_only = True
    fast_lbfgs.optimiser.gradient_algorithm = _core.GradientAlgorithm.lbfgs
    return {"reference": reference, "tempered": tempered, "importance": importance,
            "importance_1stage": one_stage,
            "map": fast, "map_gradient": fast_gradient, "map_lbfgs": fast_lbfgs}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=80)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    bank = TemplateBank()
    convolver = PSFConvolver(gaussian_psf(), STAMP)
    galaxies = simulate(args.n, args.seed, bank, convolver)
    ratio = gradient_cost_ratio(galaxies[0][0])
    rows = {name: [] for name in configs()}
    for i, (likelihood, snr) in enumerate(galaxies):
        for name, config in configs().items():
            t = time.perf_counter()
            r = _core.measure_group(likelihood, [i + 1], config)[0]
            r["seconds"] = time.perf_counter() - t
            r["true_snr"] = snr
            rows[name].append(r)

    def column(name, key):
        return np.array([r[key] for r in rows[name]], dtype=float)

    ref_e = np.stack([column("reference", "e1"), column("reference", "e2")])
    ref_var = np.stack([column("reference", "e1_var"), column("reference", "e2_var")])
    snr = column("reference", "true_snr")
    edges = [8, 15, 30, 60, 100]
    print(f"# {args.n} galaxies, seed {args.seed}; value+gradient / value cost = {ratio:.2f}")
    print("\n| method | SNR bin | n | pull rms e1 | pull rms e2 | var ratio e1 | var ratio e2 |")
    print("|---|---|---|---|---|---|---|")
    for name in ("tempered", "importance_1stage", "importance"):
        e = np.stack([column(name, "e1"), column(name, "e2")])
        var = np.stack([column(name, "e1_var"), column(name, "e2_var")])
        pull = (e - ref_e) / np.sqrt(ref_var)
        for lo, hi in zip(edges[:-1], edges[1:]):
            m = (snr >= lo) & (snr < hi)
            print(f"| {name} | {lo}-{hi} | {m.sum()} | "
                  f"{np.sqrt(np.mean(pull[0, m] ** 2)):.3f} | "
                  f"{np.sqrt(np.mean(pull[1, m] ** 2)):.3f} | "
                  f"{np.median(var[0, m] / ref_var[0, m]):.3f} | "
                  f"{np.median(var[1, m] / ref_var[1, m]):.3f} |")
    print("\n| method | s/object (mean) | value calls | gradient calls | "
          "equivalent calls (median) | optimiser equivalent calls (median) | ESS/s e1 | "
          "ESS/s e2 | gradient / importance fallbacks |")
    print("|---|---|---|---|---|---|---|---|---|")
    gradient_bit = lensmc.MEASUREMENT_FLAGS["GRADIENT_FALLBACK"]
    importance_bit = lensmc.MEASUREMENT_FLAGS["IMPORTANCE_FALLBACK"]
    for name in rows:
        seconds = column(name, "seconds")
        calls = column(name, "likelihood_calls")
        gcalls = column(name, "gradient_calls")
        equivalent = calls + ratio * gcalls
        # The pre-optimisation alone: its value calls, and its gradient calls (all but the
        # 2n = 10 of the gradient Hessian, which the gradient paths make after it).
        optimiser = column(name, "optimiser_calls") + ratio * np.maximum(gcalls - 10, 0)
        flags = np.array([r["flags"] for r in rows[name]])
        if name.startswith("map"):
            ess1 = ess2 = "-"
        else:
            ess1 = f"{np.median(column(name, 'ess_e1') / seconds):.0f}"
            ess2 = f"{np.median(column(name, 'ess_e2') / seconds):.0f}"
        print(f"| {name} | {seconds.mean() * 1e3:.1f} ms | {np.median(calls):.0f} | "
              f"{np.median(gcalls):.0f} | {np.median(equivalent):.0f} | "
              f"{np.median(optimiser):.0f} | {ess1} | {ess2} | "
              f"{int(np.sum((flags & gradient_bit) != 0))} / "
              f"{int(np.sum((flags & importance_bit) != 0))} |")
    print("\n| method | " + " | ".join(f"SNR {lo}-{hi}" for lo, hi in zip(edges[:-1], edges[1:]))
          + " | all |")
    print("|---|" + "---|" * len(edges))
    for name in ("importance_1stage", "importance"):
        flags = np.array([r["flags"] for r in rows[name]])
        fell = (flags & importance_bit) != 0
        cells = []
        for lo, hi in zip(edges[:-1], edges[1:]):
            m = (snr >= lo) & (snr < hi)
            cells.append(f"{int(fell[m].sum())}/{int(m.sum())}")
        print(f"| {name} fallbacks | " + " | ".join(cells) + f" | {int(fell.sum())}/{fell.size} |")
    sigma = np.sqrt(ref_var)
    for a, b in (("map", "map_gradient"), ("map", "map_lbfgs"), ("tempered", "importance")):
        d = np.stack([column(b, "e1_map") - column(a, "e1_map"),
                      column(b, "e2_map") - column(a, "e2_map")]) / sigma
        print(f"\nMAP {b} vs {a}: |dMAP|/sigma max {np.abs(d).max():.4f}, "
              f"median {np.median(np.abs(d)):.5f}, over 0.1: {int(np.sum(np.abs(d).max(0) > 0.1))}")
    # In MAP mode the estimate is the MAP, so chi2 there is -2 ln L at each optimiser's end.
    dchi2 = column("map_gradient", "chi2") - column("map", "chi2")
    d = np.stack([column("map_gradient", "e1_map") - column("map", "e1_map"),
                  column("map_gradient", "e2_map") - column("map", "e2_map")]) / sigma
    far = np.abs(d).max(0) > 0.1
    print(f"MAP-only runs: chi2(gradient) - chi2(derivative-free): median {np.median(dchi2):.4f}, "
          f"min {dchi2.min():.4f}, max {dchi2.max():.4f}; where they differ by > 0.1 sigma: "
          f"{np.round(dchi2[far], 4).tolist()} (negative: the gradient MAP is the better one)")


if __name__ == "__main__":
    main()
