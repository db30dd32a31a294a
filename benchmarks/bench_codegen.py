"""Nanoseconds per real-time frame of the generated C code for the rotor (target <= 1 us).

Generates the rotor's two-step AB2 frame at 35 Hz (``optdisc.export.codegen.generate_c``), compiles
it with ``cc -std=c99 -O2`` together with a timing driver, and times ``--frames`` frames in C
with ``clock_gettime(CLOCK_MONOTONIC)`` (the best of ``--repeats`` runs; the input alternates
between two values so no frame is the same). Printed beside the Python stepping of the same
frame (``plant.rhs_function`` + ``optdisc.families.registry.step_function``, as
``optdisc.analysis.simulate``
and the tests do it), per frame.

Run: ``python benchmarks/bench_codegen.py [--frames N] [--repeats N] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from optdisc.export.codegen import generate_c
from optdisc.families.registry import get_formula, step_function
from optdisc.model.loading import load_plant

TARGET_NS = 1000.0

DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "rotor_frame.h"
int main(int argc, char** argv) {
    long long frames = atoll(argv[1]), k;
    int repeats = atoi(argv[2]), r;
    double best = 1e300, y[ROTOR_FRAME_NY], u[ROTOR_FRAME_NU], check = 0.0;
    for (r = 0; r < repeats; ++r) {
        rotor_frame_state s;
        struct timespec t0, t1;
        double ns;
        rotor_frame_init(&s);
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (k = 0; k < frames; ++k) {
            u[0] = rotor_frame_u0[0] + ((k & 64) ? 0.01 : 0.0);
            rotor_frame_step(&s, u, y);
        }
        clock_gettime(CLOCK_MONOTONIC, &t1);
        ns = ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / (double)frames;
        if (ns < best) best = ns;
        check += s.x[0] + y[0];
    }
    printf("%.3f %.17g\n", best, check);
    return 0;
}
"""


def c_ns_per_frame(frames: int, repeats: int) -> tuple[float, str]:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise SystemExit("no C compiler (cc/gcc) on PATH")
    plant = load_plant("rotor")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        gen = generate_c(plant, 35.0, get_formula("ab2").beta_vector(plant.n), 2, d,
                         formula="ab2")
        (d / "driver.c").write_text(DRIVER)
        exe = d / "bench"
        subprocess.run([cc, "-std=c99", "-O2", "-Wall", "-I", str(d), str(d / "driver.c"),
                        str(gen.source), "-lm", "-o", str(exe)], check=True)
        out = subprocess.run([str(exe), str(frames), str(repeats)], check=True,
                             capture_output=True, text=True).stdout.split()
        version = subprocess.run([cc, "--version"], capture_output=True,
                                 text=True).stdout.splitlines()[0]
    return float(out[0]), version


def python_ns_per_frame(frames: int, repeats: int) -> float:
    plant = load_plant("rotor")
    op = plant.trim()
    step = step_function(2, plant.n)
    beta = get_formula("ab2").beta_vector(plant.n)
    dt = 1.0 / 35.0
    best = np.inf
    for _ in range(repeats):
        x, xdot_prev = op.x0.copy(), plant.rhs(op.x0, op.u0)
        t0 = time.perf_counter()
        for k in range(frames):
            u = op.u0 + (0.01 if k & 64 else 0.0)
            plant.output_function(x, u)
            xdot = plant.rhs_function(x, u).full().ravel()
            x = step(x, xdot, xdot_prev, beta, dt).full().ravel()
            xdot_prev = xdot
        best = min(best, (time.perf_counter() - t0) / frames * 1e9)
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=5_000_000, help="C frames per run")
    ap.add_argument("--repeats", type=int, default=5, help="runs (best is reported)")
    ap.add_argument("--python-frames", type=int, default=5_000, help="Python frames per run")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    c_ns, compiler = c_ns_per_frame(args.frames, args.repeats)
    py_ns = python_ns_per_frame(args.python_frames, args.repeats)
    out = {"c_ns_per_frame": c_ns, "python_ns_per_frame": py_ns, "target_ns": TARGET_NS,
           "meets_target": c_ns <= TARGET_NS, "speedup": py_ns / c_ns, "compiler": compiler,
           "flags": "-std=c99 -O2", "frames": args.frames, "repeats": args.repeats,
           "machine": platform.machine(), "python": platform.python_version()}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"rotor two-step frame (rhs + outputs + update), {compiler}, -std=c99 -O2")
    print(f"  C:      {c_ns:9.1f} ns/frame (best of {args.repeats} x {args.frames} frames; "
          f"target <= {TARGET_NS:.0f} ns: {'met' if c_ns <= TARGET_NS else 'NOT met'})")
    print(f"  Python: {py_ns:9.1f} ns/frame (casadi Function calls; {py_ns / c_ns:.0f}x slower)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
