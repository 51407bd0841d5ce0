"""Profile the per-message work of localisation and tf_tree (decode, integrate, build, encode)
with cProfile, in-process, and print the cost per sample and the top functions.

    python -m bench.profile_hot_path [--samples 20000]

This is where 47.7 us per sample (numpy called on scalars) became 5.9 us.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import time

from odos.config import load_config
from schemas import Codec, Header, Odometry, TFMessage, Time, WheelEncoders
from services.localisation.core import Localisation
from services.tf_tree.core import TfTree


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=20000)
    n = ap.parse_args(argv).samples
    settings = load_config(env={}).settings
    wc, oc, tc = Codec(WheelEncoders), Codec(Odometry), Codec(TFMessage)
    wheels = [
        wc.encode(
            WheelEncoders(
                header=Header(stamp=Time.from_sec(1000 + i * 0.01)),
                right_ticks=i * 10,
                left_ticks=i * 9,
            )
        )
        for i in range(n)
    ]

    def localisation():
        loc = Localisation(settings)
        out = []
        for p in wheels:
            m = wc.decode(p)
            loc.update(m)
            out.append(oc.encode(loc.message(m.header.stamp)))
        return out

    odoms = localisation()

    def tf_tree():
        tree = TfTree(settings)
        for p in odoms:
            tc.encode(tree.from_odometry(oc.decode(p)))

    for name, fn in (
        ("localisation: wheels -> odom", localisation),
        ("tf_tree: odom -> tf", tf_tree),
    ):
        start = time.perf_counter()
        fn()
        print(f"{name}: {(time.perf_counter() - start) / n * 1e6:.1f} us per sample")
        prof = cProfile.Profile()
        prof.runcall(fn)
        text = io.StringIO()
        pstats.Stats(prof, stream=text).sort_stats("tottime").print_stats(8)
        print("\n".join(text.getvalue().splitlines()[4:20]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
