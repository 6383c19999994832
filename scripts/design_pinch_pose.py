"""Designs a thumb-index pinch (sata.robot.pinch.design_pinch) and prints it, to paste into
sata/robot/constants.py. Usage: .venv/bin/python scripts/design_pinch_pose.py [GAP_MM]"""

from __future__ import annotations

import sys

from sata.robot.pinch import design_pinch

if __name__ == "__main__":
    gap_mm = float(sys.argv[1]) if len(sys.argv) > 1 else 0.0
    pose, figures = design_pinch(gap_mm * 1e-3)
    print(", ".join(f"{k} {v:.2f}" for k, v in figures.items()))
    print("{" + ", ".join(f'"{n}": {v:.3f}' for n, v in pose.items()) + "}")
