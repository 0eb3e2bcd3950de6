"""Measure the benchmark galaxies with the *published* LensMC (the reference side of
``measure_speed.py``).

Run with the interpreter of the isolated venv that holds the published package (see
``setup_published_venv.sh``); ``measure_speed.py`` does this for you::

    benchmarks/.venv-published/bin/python benchmarks/published_measure.py \
        --sims build/bench-measure/sims_....npz --out build/bench-measure/published.json

It reads the 384 x 384 px images, the oversampled PSF and the WCS written by
``measure_speed.py``, and calls ``lensmc.measure_shear`` once per galaxy per mode:

* ``mcmc``: the package defaults (maximisation, then 500 burn-in + 200 kept MCMC samples);
* ``fast``: ``mode='fast'`` (maximisation only, the MAP; no errors or weight).

Every call gets the full 384 px image, a TAN WCS (0.1"/px, north up, east left), the nominal
(RA, Dec) of the galaxy, the known noise (``rms``) and a zero background (``dc``) so that the
package does not estimate them, one PSF object (the x3-oversampled even-sized array, its
pixel response initialised once with ``initialise_pixelavg_ft``) and the working arrays
allocated once with ``alloc_working_arrays`` (timed separately, not per object). Each call is
timed with ``time.perf_counter`` (wall) and ``time.process_time`` (CPU); everything ``measure_shear`` does (stamp extraction,
segmentation, sigma clipping, PSF Fourier transforms, optimisation, MCMC, goodness of fit) is
inside the timing.

It also times one bulge+disc likelihood evaluation at 64 px (``lensmc.likelihood.log_likl``
with two ``generate_model`` calls forced to 64 px, the way ``measure_shear`` builds its model
functions), on one of the images.

The result is one JSON object written to ``--out``. This script imports nothing from our
own package.
"""

import argparse
import json
import os
import sys
import time
import traceback

import numpy as np
from astropy.wcs import WCS

from lensmc import measure_shear
from lensmc.galaxy_model import alloc_working_arrays, generate_model
from lensmc.image import Image
from lensmc.likelihood import log_likl
from lensmc.psf import PSF

OVERSAMPLING = 3
HL_TO_EXP = 0.15  # bulge half-light radius / disc scale length (the package default)

# Fields copied from each LensMCResults (missing or None -> NaN).
FIELDS = ('e1', 'e2', 're', 'bulgefrac', 'flux', 'snr', 'chi2', 'w', 'e1_err', 'e2_err',
          'acc', 'flag', 'likl_calls_optim', 'likl_calls_mcmc')


def make_wcs(crval, crpix, cd):
    """TAN WCS with the given reference point (deg), FITS 1-based crpix and CD (deg/px)."""
    w = WCS(naxis=2)
    w.wcs.ctype = ['RA---TAN', 'DEC--TAN']
    w.wcs.crval = [float(v) for v in crval]
    w.wcs.crpix = [float(v) for v in crpix]
    w.wcs.cd = np.asarray(cd, dtype=float)
    return w


def as_float(value):
    """A JSON-friendly float (NaN for None, arrays of size 1 unwrapped)."""
    if value is None:
        return float('nan')
    value = np.asarray(value, dtype=float)
    return float(value.ravel()[0]) if value.size else float('nan')


def measure_all(sims, wcs, psf, working_arrays, mode, fftw_flags, seed, limit=None):
    """Run measure_shear on every image; return per-object lists and timings."""
    n = len(sims['images']) if limit is None else min(limit, len(sims['images']))
    sigma = float(sims['sigma'])
    ra, dec = wcs.all_pix2world(sims['x'][:n], sims['y'][:n], 0)
    out = {k: [] for k in FIELDS}
    out.update(seconds=[], cpu_seconds=[], error=[])
    for i in range(n):
        image = Image(np.asarray(sims['images'][i], dtype=np.float32), wcs=wcs,
                      rms=sigma, dc=0.0)
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            res = measure_shear(image, id_=i + 1, ra=float(ra[i]), dec=float(dec[i]), psf=psf,
                                working_arrays=working_arrays, seed=seed + i,
                                fftw_flags=fftw_flags, mode=mode, log_level='warning')
            error = None
        except Exception as exc:  # a failure is a result, not a crash of the benchmark
            res, error = None, f'{type(exc).__name__}: {exc}'
            traceback.print_exc(file=sys.stderr)
        out['seconds'].append(time.perf_counter() - t0)
        out['cpu_seconds'].append(time.process_time() - c0)
        if res is not None and not getattr(res, 'has_values', False):
            error = 'no results (has_values False)'
        out['error'].append(error)
        for k in FIELDS:
            out[k].append(as_float(getattr(res, k, None)) if error is None else float('nan'))
        if (i + 1) % 10 == 0 or i + 1 == n:
            print(f'published {mode or "mcmc"}: {i + 1}/{n} done, '
                  f'{sum(out["seconds"]):.1f} s so far', file=sys.stderr, flush=True)
    return out


def time_log_likl(sims, psf, working_arrays, min_seconds=0.5, repeats=5):
    """Median wall and CPU time (ms) of one bulge+disc log_likl at 64 px (first image)."""
    data = [np.asarray(sims['images'][0], dtype=np.float32)]
    size = data[0].shape[0]
    weight = [np.full((size, size), 1.0 / float(sims['sigma']) ** 2, dtype=np.float32)]
    const = -0.5 * float(np.sum(data[0].astype(np.float64) ** 2 * weight[0]))
    distortion = 0.1 * np.eye(2)
    psf_ft = psf.ft[0]

    def component(templates, scale):
        def model(p):
            return generate_model(p[0], p[1], scale * p[2], p[3], p[4], templates, psf_ft,
                                  working_arrays, astrometric_distortion=distortion,
                                  pixel_scale=0.1, odim_min=64)
        return model

    bulge = [component(working_arrays.bulge_ht, HL_TO_EXP)]
    disc = [component(working_arrays.disc_ht, 1.0)]
    params = [np.array([0.2 + 0.01 * np.sin(k), -0.1 + 0.01 * np.cos(k),
                        0.3 * (1 + 0.02 * np.sin(1.7 * k)), 0.01 * np.sin(2.3 * k),
                        0.01 * np.cos(2.9 * k)]) for k in range(97)]
    shape = disc[0](params[0]).shape
    if shape != (64, 64):
        raise RuntimeError(f'expected 64 px models, got {shape}')
    k = 0

    def call():
        nonlocal k
        log_likl(data, params[k % len(params)], bulge, disc, weight, const)
        k += 1

    t0 = time.perf_counter()
    n_warm = 0
    while time.perf_counter() - t0 < 0.1 or n_warm < 10:
        call()
        n_warm += 1
    n_calls = max(20, int(min_seconds * n_warm / (time.perf_counter() - t0)))
    per_call, per_call_cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n_calls):
            call()
        per_call.append((time.perf_counter() - t0) / n_calls)
        per_call_cpu.append((time.process_time() - c0) / n_calls)
    return 1e3 * float(np.median(per_call)), 1e3 * float(np.median(per_call_cpu))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--sims', required=True, help='.npz written by measure_speed.py')
    parser.add_argument('--out', required=True, help='JSON output file')
    parser.add_argument('--modes', default='mcmc,fast', help='comma list of mcmc, fast')
    parser.add_argument('--fftw', choices=('estimate', 'measure'), default='estimate',
                        help='FFTW planner flag for working arrays, PSF and measure_shear')
    parser.add_argument('--seed', type=int, default=12345, help='seed of object i is seed+i')
    parser.add_argument('--limit', type=int, default=None, help='measure only the first N')
    parser.add_argument('--skip-likelihood', action='store_true')
    args = parser.parse_args()

    fftw_flags = ('FFTW_ESTIMATE',) if args.fftw == 'estimate' else ('FFTW_MEASURE',)
    sims = dict(np.load(args.sims))
    wcs = make_wcs(sims['wcs_crval'], sims['wcs_crpix'], sims['wcs_cd'])

    t0 = time.perf_counter()
    working_arrays = alloc_working_arrays(1.0, 1.0, oversampling=OVERSAMPLING, dtype=np.float32,
                                          fftw_flags=fftw_flags)
    alloc_seconds = time.perf_counter() - t0

    psf_array = np.asarray(sims['psf'], dtype=np.float32)
    if psf_array.shape[0] % 2 or int(sims['psf_centre']) != psf_array.shape[0] // 2:
        raise RuntimeError('the published code needs an even PSF centred at N/2')
    t0 = time.perf_counter()
    psf = PSF(psf_array, oversampling=OVERSAMPLING)
    psf.initialise_pixelavg_ft(oversampling=OVERSAMPLING, fftw_flags=fftw_flags)
    pixelavg_seconds = time.perf_counter() - t0

    result = {
        'alloc_working_arrays_seconds': alloc_seconds,
        'initialise_pixelavg_ft_seconds': pixelavg_seconds,
        'fftw_flags': list(fftw_flags),
        'modes': {},
    }
    for mode in [m.strip() for m in args.modes.split(',') if m.strip()]:
        if mode not in ('mcmc', 'fast'):
            raise SystemExit(f'unknown mode {mode}')
        result['modes'][mode] = measure_all(sims, wcs, psf, working_arrays,
                                            None if mode == 'mcmc' else 'fast',
                                            fftw_flags, args.seed, args.limit)

    if not args.skip_likelihood:
        # The PSF transform at every model size, as measure_shear computes it per object.
        psf.calculate_ft(oversampling=OVERSAMPLING, dtype=np.float32, fftw_flags=fftw_flags)
        result['log_likl_64px_ms'], result['log_likl_64px_cpu_ms'] = \
            time_log_likl(sims, psf, working_arrays)

    from importlib.metadata import version
    result['versions'] = {'lensmc': version('lensmc'), 'numpy': np.__version__,
                          'python': sys.version.split()[0]}
    result['threads_env'] = {k: os.environ.get(k) for k in
                             ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS')}
    with open(args.out, 'w') as fo:
        json.dump(result, fo)


if __name__ == '__main__':
    main()
