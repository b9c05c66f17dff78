import os
import sys
from pathlib import Path

os.environ.setdefault("BENCH_PROGRESS", "0")
sys.path.insert(0, str(Path(__file__).parent))  # the benchmark modules import _victims
