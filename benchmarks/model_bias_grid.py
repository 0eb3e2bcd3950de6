"""Template-setting grid for ``benchmarks/model_bias.py --grid``: noiseless MAP ring tests of
every candidate TemplateBank on the same galaxies, the cost of each candidate, and the
ranking that chose the defaults (benchmarks/README.md, "Template defaults from model bias").

Every galaxy of every family is drawn once (the ``matched`` family once per candidate: it
is drawn from the candidate's own model) and fitted with each candidate's bank, so the
candidates are compared on identical pixels and their differences are paired.

The rule: over the families of :data:`RULE_FAMILIES`, a family's m is (m1 + m2) / 2 of its pooled ring; a candidate's score is its
worst |m| over the families, then its mean |m| (ties). The Sérsic family is also split
into its n = 1..4 sub-cases (galaxy k has n = 1 + k % 4) so that a sub-case no candidate
fixes is visible.
"""

import itertools
import math
import time

import numpy as np

import model_bias as mb

#: Module-level cache of the banks a worker process has built (keyed by the settings).
_BANKS: dict = {}


def parse_settings(items):
    """``NAME=VALUE`` strings (NAME in :data:`model_bias.TEMPLATE_FIELDS`) as a dict."""
    out = {}
    for item in items or ():
        name, _, value = item.partition("=")
        if name not in mb.TEMPLATE_FIELDS or not value:
            raise SystemExit(f"--template/--grid: expected NAME=VALUE with NAME in "
                             f"{', '.join(mb.TEMPLATE_FIELDS)}; got {item!r}")
        out[name] = value
    return out


def parse_grid(items):
    """``NAME=V1,V2,...`` strings: the Cartesian product, a list of {NAME: value} dicts."""
    axes = {name: [float(v) for v in values.split(",")]
            for name, values in parse_settings(items).items()}
    names = list(axes)
    return [dict(zip(names, values))
            for values in itertools.product(*(axes[n] for n in names))]


def label(settings):
    """Short name of a candidate: disc truncation, n_b, r_h/r_e, bulge truncation."""
    return (f"d{settings['disc_truncation']:g}/n{settings['bulge_sersic_index']:g}/"
            f"r{settings['bulge_size_ratio']:g}/b{settings['bulge_truncation']:g}")


def _key(settings):
    return tuple(sorted(settings.items()))


def _bank(settings):
    import lensmc

    key = _key(settings)
    if key not in _BANKS:
        _BANKS[key] = lensmc.TemplateBank(**settings)
    return _BANKS[key]


def _draw_rings(gal, n, offsets, psf, wcs, gmag, gsp):
    """Noiseless images (rotation x shear) of `gal`, as model_bias.galaxy_job draws them."""
    import galsim

    images = []
    for r, offset in enumerate(offsets):
        rotated = gal.rotate(r * 45.0 * galsim.degrees)
        row = []
        for s1, s2 in mb.SHEARS:
            image = galsim.ImageD(n, n, wcs=wcs)
            galsim.Convolve(rotated.shear(g1=s1 * gmag, g2=s2 * gmag), psf,
                            gsparams=gsp).drawImage(image, method="auto", offset=offset)
            row.append(image.array.copy())
        images.append(row)
    return images


def grid_galaxy_job(args):
    """Galaxy `k` of `family` fitted (MAP, noiseless) with every candidate.

    Returns (family, k, dict): ``e_map`` (candidates, rotations, shears, 2), ``flags`` and
    ``cpu`` (seconds per candidate, summed over the galaxy's fits).
    """
    family, k, seed, gmag, psf_image, candidates = args
    import galsim

    import lensmc

    gal, re = mb.draw_family(family, k, seed, mb.PAPER_MODEL)
    n = mb.stamp_size(re)
    wcs = galsim.JacobianWCS(*mb.JACOBIAN.ravel())
    psf = galsim.InterpolatedImage(
        galsim.Image(psf_image, wcs=galsim.JacobianWCS(*(mb.JACOBIAN / mb.OVERSAMPLING).ravel())),
        x_interpolant="lanczos11")
    gsp = galsim.GSParams(folding_threshold=1e-3, maxk_threshold=1e-4)
    conv = lensmc.PSFConvolver(psf_image, stamp_size=n, oversampling=mb.OVERSAMPLING)
    config = lensmc.MeasureConfig()
    config.seed = seed
    config.map_only = True
    rng = np.random.default_rng([seed, 99, mb.FAMILIES.index(mb.rng_family(family)), k])
    offsets = [rng.uniform(-0.5, 0.5, 2) for _ in range(mb.ROTATIONS)]
    centre = (n - 1) / 2.0
    shared = None if family == "matched" else _draw_rings(gal, n, offsets, psf, wcs, gmag, gsp)
    shape = (len(candidates), mb.ROTATIONS, len(mb.SHEARS))
    e_map = np.full(shape + (2,), np.nan)
    flags = np.zeros(shape, dtype=np.int64)
    cpu = np.zeros(len(candidates))
    for c, settings in enumerate(candidates):
        bank = _bank(settings)
        images = shared
        if images is None:
            own = mb.draw_family(family, k, seed, settings)[0]
            images = _draw_rings(own, n, offsets, psf, wcs, gmag, gsp)
        for r in range(mb.ROTATIONS):
            # Noiseless stamps weighted as if at SNR 1000 (the weight only scales chi^2).
            flux = 1000.0 / math.sqrt(float(np.sum(images[r][0] ** 2)))
            for s, (s1, _) in enumerate(mb.SHEARS):
                ident = 1000 * k + 10 * r + (0 if s1 else 1)
                t0 = time.process_time()
                exposure = lensmc.Exposure(flux * images[r][s], np.ones((n, n)), conv,
                                           mb.JACOBIAN,
                                           [(centre + offsets[r][0], centre + offsets[r][1])])
                fit = lensmc.measure_group([exposure], [ident], bank, config)[0]
                cpu[c] += time.process_time() - t0
                e_map[c, r, s] = fit["map"][:2]
                flags[c, r, s] = fit["flags"]
    return family, k, {"e_map": e_map, "flags": flags, "cpu": cpu, "re": re}


def _m_and_c(e, gmag):
    m1, m2, c1, c2 = mb.ring_bias(e, gmag)
    return np.array([m1, m2, c1, c2, 0.5 * (m1 + m2)])


def _jackknife(fn, arrays):
    """fn(*arrays) and its jackknife error over the first axis (galaxies)."""
    full = fn(*arrays)
    n = arrays[0].shape[0]
    if n < 2:
        return full, np.full_like(full, np.nan)
    parts = np.array([fn(*(np.delete(a, i, 0) for a in arrays)) for i in range(n)])
    return full, np.sqrt((n - 1) / n * np.sum((parts - parts.mean(axis=0)) ** 2, axis=0))


def analyse_grid(results, candidates, gmag, reference=0):
    """Per candidate and family: m1, m2, c1, c2, m and errors, m - m(reference) (paired)."""
    groups = {}
    for family, k, out in results:
        groups.setdefault(family, []).append((k, out))
        if family == "sersic":
            groups.setdefault(f"sersic_n{1 + k % 4}", []).append((k, out))
    rows = []
    for family, members in groups.items():
        e = np.stack([o["e_map"] for _, o in sorted(members, key=lambda m: m[0])])
        flags = np.stack([o["flags"] for _, o in members])
        cpu = np.sum([o["cpu"] for _, o in members], axis=0) / (
            len(members) * mb.ROTATIONS * len(mb.SHEARS))
        for c, settings in enumerate(candidates):
            value, err = _jackknife(lambda x: _m_and_c(x, gmag), [e[:, c]])
            diff, diff_err = _jackknife(
                lambda x, y: _m_and_c(x, gmag)[4] - _m_and_c(y, gmag)[4],
                [e[:, c], e[:, reference]])
            rows.append({"candidate": label(settings), "settings": settings, "family": family,
                         "galaxies": len(members), "bias": value.tolist(),
                         "error": err.tolist(), "m_minus_reference": float(diff),
                         "m_minus_reference_error": float(diff_err),
                         "flagged": float(np.mean(flags[:, c] != 0)),
                         "cpu_per_fit": float(cpu[c])})
    return rows


#: The families of the rule (issue 11's list and the matched control). The paper family is
#: reported beside them: what a candidate loses on galaxies exactly like the paper's model.
RULE_FAMILIES = tuple(f for f in mb.FAMILIES if f != "paper")


def rank(rows, families=RULE_FAMILIES):
    """Candidates ordered by (worst |m| over `families`, mean |m|); one summary dict each."""
    summary = {}
    for row in rows:
        if row["family"] not in families:
            continue
        entry = summary.setdefault(row["candidate"], {"candidate": row["candidate"],
                                                      "settings": row["settings"], "m": {}})
        entry["m"][row["family"]] = (row["bias"][4], row["error"][4])
    for entry in summary.values():
        absm = [abs(m) for m, _ in entry["m"].values()]
        entry["worst"] = max(absm)
        entry["worst_family"] = max(entry["m"], key=lambda f: abs(entry["m"][f][0]))
        entry["mean"] = float(np.mean(absm))
    return sorted(summary.values(), key=lambda e: (e["worst"], e["mean"]))


def candidate_cost(settings, psf_image, repeats=200):
    """Bank build time (s), table memory (bytes), template accuracy, likelihood call time.

    Accuracy: the largest |interpolated - direct quadrature| of both components at 60 kappa
    between table nodes up to kappa_max. The likelihood call: one flux-marginalised ln L of a
    0.3" galaxy on a 64-pixel stamp, the median of `repeats` calls.
    """
    import lensmc
    from lensmc import _core

    t0 = time.perf_counter()
    bank = lensmc.TemplateBank(**settings)
    build = time.perf_counter() - t0
    intervals = math.ceil(settings["kappa_max"] / bank.config.kappa_step)
    # Two quintic tables (6 coefficients) and the interleaved cubic render table (8 per
    # interval, 5 times finer); one extra all-zero interval each.
    memory = 8 * (2 * 6 * (intervals + 1) + 8 * (5 * intervals + 1))
    kappas = np.concatenate([np.geomspace(0.013, settings["kappa_max"] * 0.999, 60)])
    accuracy = max(abs(float(bank.value(c, np.array([k]))[0]) - bank.exact(c, float(k)))
                   for c in ("disc", "bulge") for k in kappas)
    conv = lensmc.PSFConvolver(psf_image, stamp_size=64, oversampling=mb.OVERSAMPLING)
    y, x = np.mgrid[:64, :64]
    data = np.exp(-0.5 * ((x - 31.5) ** 2 + (y - 31.5) ** 2) / 9.0)
    exposure = lensmc.Exposure(data, np.ones((64, 64)), conv, mb.JACOBIAN, [(31.5, 31.5)])
    likelihood = _core.Likelihood(bank._core, [exposure._core], lensmc.MeasureConfig().prior)
    params = _core.GalaxyParams(0.2, -0.1, 0.3, 0.01, 0.02)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        likelihood.marginal(params)
        times.append(time.perf_counter() - t0)
    return {"build_seconds": build, "table_bytes": memory, "accuracy": accuracy,
            "likelihood_seconds": float(np.median(times)),
            "disc_flux_kept": bank.truncated_flux_fraction("disc"),
            "bulge_flux_kept": bank.truncated_flux_fraction("bulge"),
            # The stamp rule (>= 18 r_e, radius 9 r_e) holds the truncated disc if <= 9.
            "stamp_rule_holds": settings["disc_truncation"] <= 9.0
            and settings["bulge_truncation"] * settings["bulge_size_ratio"] <= 9.0}


def print_grid(rows, ranking, costs):
    """Markdown: the ranking with costs, then m per family and candidate."""
    families = [f for f in mb.FAMILIES if any(r["family"] == f for r in rows)]
    subs = sorted({r["family"] for r in rows if r["family"].startswith("sersic_n")})
    print("| rank | candidate | worst \\|m\\| (1e-3) | worst family | mean \\|m\\| (1e-3) | "
          + " | ".join(f"{f}" for f in families + subs) + " | CPU/fit (ms) | build (s) |")
    print("|---" * (7 + len(families) + len(subs)) + "|")
    by_key = {(r["candidate"], r["family"]): r for r in rows}
    for i, entry in enumerate(ranking):
        name = entry["candidate"]
        cells = []
        for f in families + subs:
            r = by_key.get((name, f))
            cells.append("" if r is None else f"{1e3 * r['bias'][4]:+.1f} ± {1e3 * r['error'][4]:.1f}")
        cpu = by_key[(name, families[0])]["cpu_per_fit"]
        cost = costs.get(name, {})
        print(f"| {i + 1} | {name} | {1e3 * entry['worst']:.1f} | {entry['worst_family']} | "
              f"{1e3 * entry['mean']:.1f} | " + " | ".join(cells)
              + f" | {1e3 * cpu:.0f} | {cost.get('build_seconds', float('nan')):.2f} |")
    print()
    print("| candidate | build (s) | table (MB) | max template error | ln L call (ms) | "
          "disc flux kept | bulge flux kept | stamp >= 18 r_e holds |")
    print("|---|---|---|---|---|---|---|---|")
    for name, cost in costs.items():
        print(f"| {name} | {cost['build_seconds']:.2f} | {cost['table_bytes'] / 1e6:.2f} | "
              f"{cost['accuracy']:.1e} | {1e3 * cost['likelihood_seconds']:.2f} | "
              f"{cost['disc_flux_kept']:.4f} | {cost['bulge_flux_kept']:.4f} | "
              f"{'yes' if cost['stamp_rule_holds'] else 'no'} |")
