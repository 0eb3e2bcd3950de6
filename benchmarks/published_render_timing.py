"""Time one-component (disc) model renders of the *published* LensMC package.

Run with the interpreter of the isolated venv that holds the published
package (see ``setup_published_venv.sh``)::

    benchmarks/.venv-published/bin/python benchmarks/published_render_timing.py

It times ``lensmc.galaxy_model.generate_model`` for a single exponential disc
at each output stamp size, with oversampling 3, pixel scale 0.1 arcsec and an
Airy-like PSF convolved with the pixel response. One-time setup (model
templates, FFTW plans, PSF and pixel-response Fourier transforms) is done
before timing. A JSON object is printed to stdout::

    {"sizes": [...], "ms_per_render": [...], "notes": "..."}

This script deliberately imports nothing from our own package.
"""

import json
import sys
import time

import numpy as np
from scipy.special import j1

from lensmc.galaxy_model import alloc_working_arrays, generate_model, odim
from lensmc.psf import calculate_psf_ft, initialise_pixelavg_ft

SIZES = (32, 48, 64, 96, 128, 192, 256)
OVERSAMPLING = 3
PIXEL_SCALE = 0.1  # arcsec per detector pixel
WAVELENGTH = 800e-9  # m, red end of a broad visible band
DIAMETER = 1.2  # m, telescope aperture

# Disc parameters: ellipticity, major-axis exponential scale length (arcsec)
# and sub-pixel position offsets (arcsec). The disc is small enough
# (18 x scale length < 32 px) for every stamp size to be selectable.
E1, E2, SCALE_LENGTH, DX, DY = 0.3, 0.1, 0.15, 0.013, -0.021


def airy_psf(n, oversampling=OVERSAMPLING, pixel_scale=PIXEL_SCALE,
             wavelength=WAVELENGTH, diameter=DIAMETER):
    """Oversampled Airy PSF in the layout the published code expects.

    Parameters
    ----------
    n : int
        Side of the square array in oversampled pixels; must be even.
    oversampling : int
        Oversampled pixels per detector pixel.
    pixel_scale : float
        Detector pixel scale in arcsec.
    wavelength, diameter : float
        Wavelength and aperture diameter in metres.

    Returns
    -------
    numpy.ndarray
        float32 array of shape ``(n, n)``, unit sum, peak at ``[n // 2, n // 2]``
        (axis 0 is y, axis 1 is x).
    """
    if n % 2:
        raise ValueError('the published code needs an even-sized PSF array')
    lam_over_d = np.degrees(wavelength / diameter) * 3600.0  # arcsec
    step = pixel_scale / oversampling  # arcsec per oversampled pixel
    u = (np.arange(n) - n // 2) * step
    r = np.hypot(u[:, None], u[None, :])
    x = np.pi * r / lam_over_d
    x[n // 2, n // 2] = 1.0  # placeholder to avoid 0/0
    psf = (2.0 * j1(x) / x) ** 2
    psf[n // 2, n // 2] = 1.0  # limit of (2 J1(x) / x)^2 at x = 0
    return (psf / psf.sum()).astype(np.float32)


def time_calls(fcn, n_calls, n_repeats):
    """Median wall time of one call to ``fcn``.

    Parameters
    ----------
    fcn : callable
        Function of no arguments.
    n_calls : int
        Calls per timed repeat.
    n_repeats : int
        Number of repeats; the median over repeats is returned.

    Returns
    -------
    float
        Median time per call in milliseconds.
    """
    per_call = []
    for _ in range(n_repeats):
        t0 = time.perf_counter()
        for _ in range(n_calls):
            fcn()
        per_call.append((time.perf_counter() - t0) / n_calls)
    return 1e3 * float(np.median(per_call))


def main(min_repeat_seconds=0.2, n_repeats=7):
    """Time disc renders at every size in ``SIZES`` and print JSON.

    Parameters
    ----------
    min_repeat_seconds : float
        Target duration of one timed repeat; sets the calls per repeat.
    n_repeats : int
        Number of timed repeats per size.
    """
    # One-time setup: templates (loaded from the package's cache file), FFTW
    # plans for every output size, and PSF x pixel-response FTs.
    working_arrays = alloc_working_arrays(1.0, 1.0, oversampling=OVERSAMPLING,
                                          dtype=np.float32)
    psf = airy_psf(OVERSAMPLING * max(odim))
    pixel_ft = initialise_pixelavg_ft(odim=odim, oversampling=OVERSAMPLING)
    psf_ft = calculate_psf_ft(psf, pixelavg_ft=pixel_ft, odim=odim,
                              oversampling=OVERSAMPLING, dtype=np.float32)
    distortion = PIXEL_SCALE * np.eye(2)  # arcsec per pixel, north up

    ms = []
    for size in SIZES:
        def render(size=size):
            # odim_min forces the output stamp size; the call does the full
            # work (Hankel resample, shift, PSF multiply, alias, inverse FFT).
            return generate_model(E1, E2, SCALE_LENGTH, DX, DY,
                                  working_arrays.disc_ht, psf_ft, working_arrays,
                                  astrometric_distortion=distortion,
                                  pixel_scale=PIXEL_SCALE, odim_min=size)

        shape = render().shape
        if shape != (size, size):
            raise RuntimeError(f'asked for {size} px, got {shape}')
        # Warm up, then pick the number of calls per repeat.
        t0 = time.perf_counter()
        n_warm = 0
        while time.perf_counter() - t0 < 0.05 or n_warm < 10:
            render()
            n_warm += 1
        per_call = (time.perf_counter() - t0) / n_warm
        n_calls = max(10, int(min_repeat_seconds / per_call))
        ms.append(round(time_calls(render, n_calls, n_repeats), 5))

    notes = (
        'published lensmc generate_model, one exponential disc '
        f'(e=({E1}, {E2}), major-axis scale length {SCALE_LENGTH} arcsec), '
        f'oversampling {OVERSAMPLING}, pixel scale {PIXEL_SCALE} arcsec, '
        f'Airy PSF lambda={WAVELENGTH * 1e9:.0f} nm D={DIAMETER} m '
        'times pixel response (folded into the PSF FT, so free at render time); '
        'do_hankel_resample=True; stamp size forced with odim_min; '
        'templates, FFTW plans and PSF FTs set up before timing; '
        f'median over {n_repeats} repeats of about {min_repeat_seconds} s each; '
        'single thread; '
        f'numpy {np.__version__}, python {sys.version.split()[0]}'
    )
    print(json.dumps({'sizes': list(SIZES), 'ms_per_render': ms, 'notes': notes}))


if __name__ == '__main__':
    main()
