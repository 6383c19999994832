"""Fits the observed usb_mate expert's plug estimator (``sata.envs.usb_mate.fit_plug_estimator``) and writes it
where the expert loads it from (or to OUT). 400 resets take about 1.5 minutes on one core.

    python scripts/fit_mate_plug_estimator.py [OUT.json] [SEEDS]
"""

import json
import os
import sys

from sata.envs.usb_mate import ESTIMATOR_PATH, fit_plug_estimator


def main(out: str = str(ESTIMATOR_PATH), n: int = 400) -> None:
    fit = fit_plug_estimator(range(n), progress=lambda k, n: print(f"\r{k}/{n} resets", end="", flush=True))
    targets = ", ".join(fit["targets"])
    print(f"\ncross-validated rms error ({targets}): {fit['cv_rms']} (target std {fit['target_std']})")
    tmp = out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(fit, f, separators=(",", ":"))
    os.replace(tmp, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:2], *(int(a) for a in sys.argv[2:3]))
