"""Fits the observed usb_mate expert's plug estimator (``sata.envs.usb_mate.fit_plug_estimator``) and writes it
where the expert loads it from (or to OUT). 400 resets take about 1.5 minutes on one core.

    python scripts/fit_mate_plug_estimator.py [OUT.json] [SEEDS] [PLUG_POSTURES]

PLUG_POSTURES > 0 fits the varied-posture variant (``UsbMateConfig.plug_postures``), with its targets in the pinch
frame, and writes it to ``usb_mate_plug_estimator_postures.json`` unless OUT is given.
"""

import json
import os
import sys

from sata.envs.usb_mate import ESTIMATOR_PATH, POSTURES_ESTIMATOR_PATH, fit_plug_estimator


def main(out: str = "", n: int = 400, plug_postures: int = 0) -> None:
    out = out or str(POSTURES_ESTIMATOR_PATH if plug_postures > 0 else ESTIMATOR_PATH)
    fit = fit_plug_estimator(range(n), plug_postures=plug_postures,
                             progress=lambda k, n: print(f"\r{k}/{n} resets", end="", flush=True))  # fmt: skip
    targets = ", ".join(fit["targets"])
    print(f"\ncross-validated rms error ({targets}): {fit['cv_rms']} (target std {fit['target_std']})")
    tmp = out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(fit, f, separators=(",", ":"))
    os.replace(tmp, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:2], *(int(a) for a in sys.argv[2:4]))
