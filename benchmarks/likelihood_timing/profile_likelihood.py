#!/usr/bin/env python3
"""Where a likelihood call spends its instructions: callgrind profiles of gradient_timing.

Runs ``gradient_timing --only STAMP EXPOSURES WEIGHTS gradient CALLS`` under
``valgrind --tool=callgrind`` for each configuration and splits the instruction count (Ir)
of one ``Likelihood::marginal_gradient`` call into the value part (``marginal``: render
loop, render set-up, inverse FFTs, pixel or Fourier sums, flux solve) and the gradient part
(adjoint loop, forward FFT of the residual, residual and adjoint formation). Instruction
counts do not depend on the load of the machine, so ratios from them are stable where wall
times are not; they do not see the latency of sqrt and division, which wall times do.

    python3 benchmarks/likelihood_timing/profile_likelihood.py BUILD_DIR [--calls N]

BUILD_DIR holds the built gradient_timing (see benchmarks/README.md). Plain python3.
"""

import argparse
import re
import subprocess
import sys
import tempfile
from pathlib import Path

CONFIGS = [(96, 1, "masked"), (96, 1, "uniform"), (96, 4, "masked"), (96, 4, "uniform")]

# Inclusive costs, by the start of the demangled function name after the namespace.
INCLUSIVE = {
    "value": "lensmc::Likelihood::marginal(",
    "total": "lensmc::Likelihood::marginal_gradient(",
    "render_spectrum": "lensmc::GalaxyRenderer::render_spectrum(",
    # Since exposures share render passes, render_spectrum is a wrapper of this one.
    "render_spectra": "lensmc::GalaxyRenderer::render_spectra(",
    "render_kernel_avx2": "lensmc::detail::accumulate_avx2(",
    "render_kernel_scalar": "lensmc::detail::accumulate_scalar(",
    "inverse_fft": "lensmc::PSFConvolver::inverse_fft(",
    "solve_fluxes": "lensmc::solve_fluxes(",
    "residual_gradient": "lensmc::GalaxyRenderer::residual_gradient(",
    "adjoint_kernel_avx2": "lensmc::detail::gradient_avx2(",
    "adjoint_kernel_scalar": "lensmc::detail::gradient_scalar(",
    "forward_fft": "fftw_execute_dft_r2c",
}
# Exclusive (self) costs: the pixel and Fourier sums are inlined into normal_equations.
EXCLUSIVE = {"normal_equations_self": "lensmc::Likelihood::normal_equations("}

LINE = re.compile(r"^\s*([\d,]+)\s+\([\s\d.]+%\)\s+\S*?:(.*)$")


def costs(annotate_output, wanted):
    """Sum the Ir of the annotate lines whose function starts with each wanted prefix."""
    found = {key: 0 for key in wanted}
    for line in annotate_output.splitlines():
        m = LINE.match(line)
        if not m:
            continue
        value, function = int(m.group(1).replace(",", "")), m.group(2)
        for key, prefix in wanted.items():
            if function.startswith(prefix):
                found[key] += value
    return found


def profile(exe, stamp, exposures, weights, calls, same_psf=False):
    """Per-call Ir breakdown of one configuration."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "callgrind.out"
        subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", str(exe)]
                       + (["--same-psf"] if same_psf else [])
                       + ["--only", str(stamp), str(exposures), weights, "gradient", str(calls)],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        inclusive = subprocess.run(["callgrind_annotate", "--inclusive=yes", "--threshold=100",
                                    str(out)], check=True, text=True,
                                   stdout=subprocess.PIPE).stdout
        exclusive = subprocess.run(["callgrind_annotate", "--threshold=100", str(out)],
                                   check=True, text=True, stdout=subprocess.PIPE).stdout
    c = costs(inclusive, INCLUSIVE)
    c.update(costs(exclusive, EXCLUSIVE))
    per = {k: v / calls for k, v in c.items()}
    kernel = per["render_kernel_avx2"] + per["render_kernel_scalar"]
    render = per["render_spectra"] or per["render_spectrum"]
    adjoint = per["adjoint_kernel_avx2"] + per["adjoint_kernel_scalar"]
    value, total = per["value"], per["total"]
    rows = [
        ("value: render loop", kernel),
        ("value: render set-up (zeroing, phases)", render - kernel),
        ("value: inverse FFTs", per["inverse_fft"]),
        ("value: pixel / Fourier sums", per["normal_equations_self"]),
        ("value: flux solve", per["solve_fluxes"]),
        ("gradient: adjoint loop", adjoint),
        ("gradient: phases, coefficients", per["residual_gradient"] - adjoint),
        ("gradient: forward FFT of the residual", per["forward_fft"]),
    ]
    accounted = sum(v for _, v in rows)
    rows.append(("other (residual, adjoint formation, calls)", total - accounted))
    return value, total, rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("build_dir", type=Path)
    parser.add_argument("--calls", type=int, default=100)
    parser.add_argument("--same-psf", action="store_true",
                        help="every exposure with the first one's PSF (dithers of one PSF)")
    parser.add_argument("--configs", nargs="+", metavar="STAMP:EXPOSURES:WEIGHTS",
                        help="e.g. 96:4:masked (default: 96 px, 1 and 4 exposures, both)")
    args = parser.parse_args()
    exe = args.build_dir / "gradient_timing"
    if not exe.exists():
        sys.exit(f"{exe} not found: build benchmarks/likelihood_timing first")
    configs = CONFIGS if not args.configs else [
        (int(c.split(":")[0]), int(c.split(":")[1]), c.split(":")[2]) for c in args.configs]
    for stamp, exposures, weights in configs:
        value, total, rows = profile(exe, stamp, exposures, weights, args.calls, args.same_psf)
        print(f"\n{stamp} px, {exposures} exposure(s), {weights}"
              f"{', one PSF' if args.same_psf else ''}: value {value / 1e6:.3f} M Ir, "
              f"value+gradient {total / 1e6:.3f} M Ir, ratio {total / value:.2f}")
        print("| part | M Ir per call | share of value+gradient |")
        print("|---|---|---|")
        for name, v in rows:
            print(f"| {name} | {v / 1e6:.3f} | {100 * v / total:.1f} % |")


if __name__ == "__main__":
    main()
