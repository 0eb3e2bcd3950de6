"""Measure catalogue objects on FITS exposures with the *published* LensMC (the reference
side of ``cli_speed.py``).

Run with the interpreter of the isolated venv that holds the published package (see
``setup_published_venv.sh``); ``cli_speed.py`` does this for you::

    benchmarks/.venv-published/bin/python benchmarks/published_exposures.py \
        --image E0.fits --weight E0_weight.fits --mask E0_mask.fits --psf PSF.fits \
        [--image E1.fits ...] --catalog CAT.fits --out OUT.json --mode mcmc

One ``Image`` holds every exposure (the ADU pixels as written, each with its own TAN WCS
from its header, its good-pixel mask = the bad-pixel map is zero, its background level
``dc`` = BIAS + SKY from the header and its ``rms`` = 1/sqrt of the (uniform) weight map),
and one ``PSF`` holds the exposures' PSF images (the odd-sized, centrally peaked file padded
with one leading row and column of zeros, so that the centre is at N/2 as the package
expects; oversampling from OVERSAMP; pixel response from ``initialise_pixelavg_ft``). Each
object is one ``measure_shear`` call with its catalogue RA/Dec, a 384 px postage stamp (the
package's minimum), ``FFTW_ESTIMATE`` and either the default MCMC (``--mode mcmc``) or
``mode='fast'``. Each call is timed with ``time.perf_counter`` and ``time.process_time``:
everything the package does per object (stamp extraction, segmentation, sigma clipping,
PSF transforms, optimisation, sampling) is inside the timing; reading the files and
allocating the working arrays (once) are not.

The JSON written to ``--out`` holds per-object lists: seconds, cpu_seconds, e1, e2,
likelihood_calls (optimisation + MCMC), flag, error, and with MCMC the e1 and e2 chains.
This script imports nothing from our own package.
"""

import argparse
import json
import sys
import time
import traceback

import numpy as np
from astropy.io import fits
from astropy.table import Table
from astropy.wcs import WCS

from lensmc import measure_shear
from lensmc.galaxy_model import alloc_working_arrays
from lensmc.image import Image
from lensmc.psf import PSF

POSTAGE_STAMP = 384
FFTW_FLAGS = ('FFTW_ESTIMATE',)


def as_float(value):
    """A JSON-friendly float (NaN for None, arrays of size 1 unwrapped)."""
    if value is None:
        return float('nan')
    value = np.asarray(value, dtype=float)
    return float(value.ravel()[0]) if value.size else float('nan')


def load(args):
    """The Image (all exposures) and PSF (one per exposure) of the command line."""
    n = len(args.image)
    if not (len(args.weight) == len(args.mask) == len(args.psf) == n):
        raise SystemExit('give --weight, --mask and --psf once per --image')
    pixels, masks, wcs, dc, rms, psfs = [], [], [], [], [], []
    oversampling = None
    for k in range(n):
        with fits.open(args.image[k]) as hdul:
            header = hdul[0].header
            pixels.append(np.asarray(hdul[0].data, dtype=np.float32))
        wcs.append(WCS(header))
        dc.append(float(header['BIAS']) + float(header['SKY']))
        weight = np.asarray(fits.getdata(args.weight[k]), dtype=float)
        rms.append(float(1.0 / np.sqrt(np.median(weight[weight > 0]))))
        masks.append(np.asarray(fits.getdata(args.mask[k])) == 0)
        with fits.open(args.psf[k]) as hdul:
            psf = np.asarray(hdul[0].data, dtype=np.float32)
            oversampling = int(hdul[0].header.get('OVERSAMP', 3))
        if psf.shape[0] % 2 == 1:
            psf = np.pad(psf, ((1, 0), (1, 0)))
        psfs.append(psf)
    image = Image(pixels, mask=masks, wcs=wcs, dc=dc, rms=rms)
    psf = PSF(psfs, oversampling=oversampling)
    psf.initialise_pixelavg_ft(oversampling=oversampling, fftw_flags=FFTW_FLAGS)
    return image, psf, oversampling


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--image', action='append', required=True)
    parser.add_argument('--weight', action='append', required=True)
    parser.add_argument('--mask', action='append', required=True)
    parser.add_argument('--psf', action='append', required=True)
    parser.add_argument('--catalog', required=True, help='OBJECT_ID, RA, DEC (deg)')
    parser.add_argument('--out', required=True)
    parser.add_argument('--mode', choices=('mcmc', 'fast'), default='mcmc')
    parser.add_argument('--seed', type=int, default=1, help='seed of object i is seed + id')
    args = parser.parse_args()

    image, psf, oversampling = load(args)
    catalogue = Table.read(args.catalog)
    t0 = time.perf_counter()
    working_arrays = alloc_working_arrays(1.0, 1.0, oversampling=oversampling,
                                          dtype=np.float32, fftw_flags=FFTW_FLAGS)
    alloc_seconds = time.perf_counter() - t0

    out = {k: [] for k in ('object_id', 'seconds', 'cpu_seconds', 'e1', 'e2',
                           'likelihood_calls', 'flag', 'error', 'chain_e1', 'chain_e2')}
    for row in catalogue:
        object_id = int(row['OBJECT_ID'])
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            res = measure_shear(image, id_=object_id, ra=float(row['RA']),
                                dec=float(row['DEC']), psf=psf, postage_stamp=POSTAGE_STAMP,
                                working_arrays=working_arrays, seed=args.seed + object_id,
                                fftw_flags=FFTW_FLAGS,
                                mode='fast' if args.mode == 'fast' else None,
                                log_level='warning')
            error = None if getattr(res, 'has_values', False) else 'no results'
        except Exception as exc:  # a failure is a result, not a crash of the benchmark
            res, error = None, f'{type(exc).__name__}: {exc}'
            traceback.print_exc(file=sys.stderr)
        out['seconds'].append(time.perf_counter() - t0)
        out['cpu_seconds'].append(time.process_time() - c0)
        out['object_id'].append(object_id)
        out['error'].append(error)
        ok = error is None
        out['e1'].append(as_float(res.e1) if ok else float('nan'))
        out['e2'].append(as_float(res.e2) if ok else float('nan'))
        out['flag'].append(as_float(res.flag) if ok else float('nan'))
        calls = (as_float(getattr(res, 'likl_calls_optim', None))
                 + np.nan_to_num(as_float(getattr(res, 'likl_calls_mcmc', None)))) if ok \
            else float('nan')
        out['likelihood_calls'].append(float(calls))
        if args.mode == 'mcmc':
            samples = [getattr(res, name, None) if ok else None
                       for name in ('e1_samples', 'e2_samples')]
            for name, s in zip(('chain_e1', 'chain_e2'), samples):
                out[name].append([] if s is None else
                                 [float(v) for v in np.asarray(s, dtype=float).ravel()])
    out['alloc_working_arrays_seconds'] = alloc_seconds
    if args.mode != 'mcmc':
        del out['chain_e1'], out['chain_e2']
    with open(args.out, 'w') as stream:
        json.dump(out, stream)


if __name__ == '__main__':
    main()
