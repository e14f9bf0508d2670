"""atheris: DYNAMIXEL Protocol 2.0, instruction packets into both emulators and status
packets into the client (benchmarks/fuzz/targets_dynamixel.py). See benchmarks/fuzz/coverage.py.

    .venv/bin/python benchmarks/fuzz/fuzz_dynamixel.py -max_total_time=180 /tmp/corpus-dxl
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/, for `fuzz`

from fuzz.coverage import fuzz_main  # noqa: E402

if __name__ == "__main__":
    fuzz_main("fuzz.targets_dynamixel")
