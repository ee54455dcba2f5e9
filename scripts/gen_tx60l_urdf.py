"""Rewrites scene/assets/tx60l.urdf from scene/_urdf_tx60l.py (run after editing that module)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from scene._urdf_tx60l import write_tx60l_urdf

if __name__ == "__main__":
    print(f"wrote {write_tx60l_urdf()}")
