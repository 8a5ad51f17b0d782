"""The Mitsuba 3 anchor of `rayfarm bench --only render`: Mitsuba's built-in Cornell box,
path traced at the same size, depth and thread count, in samples per second.

    python3 -m venv ~/.cache/rayfarm/anchors-venv
    ~/.cache/rayfarm/anchors-venv/bin/pip install mitsuba
    apt-get install libllvm19      # the llvm_* variants JIT-compile through it
    DRJIT_LIBLLVM_PATH=/usr/lib/x86_64-linux-gnu/libLLVM-19.so \\
        ~/.cache/rayfarm/anchors-venv/bin/python bench/anchors/mitsuba_cornell.py

Depth: pbrt's (and rayfarm's) `maxdepth` d counts bounces, Mitsuba's `max_depth` counts
path vertices (1 is the emitter seen directly), so rayfarm's depth 8 is `--max-depth 9`
here. The first render of each variant also compiles its kernels; the figures are the
best of the renders after it.
"""

import argparse
import time

import drjit as dr
import mitsuba as mi


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--variants", default="llvm_ad_rgb,scalar_rgb")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--max-depth", type=int, default=9)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    for variant in a.variants.split(","):
        mi.set_variant(variant)
        dr.set_thread_count(a.threads)
        d = mi.cornell_box()
        d["sensor"]["film"]["width"] = a.size
        d["sensor"]["film"]["height"] = a.size
        d["sensor"]["sampler"] = {"type": "independent", "sample_count": a.spp}
        d["integrator"] = {"type": "path", "max_depth": a.max_depth}
        scene = mi.load_dict(d)
        times = []
        for i in range(a.repeat + 1):
            t = time.perf_counter()
            img = mi.render(scene, spp=a.spp, seed=i)
            dr.eval(img)
            dr.sync_thread()
            times.append(time.perf_counter() - t)
        samples = a.size * a.size * a.spp
        best = min(times[1:])
        print(
            f"mitsuba {mi.__version__} {variant:<12} cornell box {a.size}x{a.size}, "
            f"{a.spp} spp, max_depth {a.max_depth}, {a.threads} threads: "
            f"{samples / best / 1e6:.2f} Msamples/s (best of {a.repeat}; "
            f"first render {times[0]:.2f} s with compilation)"
        )


if __name__ == "__main__":
    main()
