from __future__ import annotations

import os
import sys

# The tiny environment module is importable as `tiny` (also by a server started as a process).
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
