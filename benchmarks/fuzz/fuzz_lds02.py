"""atheris: the LDS02 codec and its revolution assembler (benchmarks/fuzz/targets_serial.py).
See benchmarks/fuzz/coverage.py.

    .venv/bin/python benchmarks/fuzz/fuzz_lds02.py -max_total_time=180 /tmp/corpus-lds02
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/, for `fuzz`

from fuzz.coverage import fuzz_main  # noqa: E402

if __name__ == "__main__":
    fuzz_main("fuzz.targets_serial", "lds02")
