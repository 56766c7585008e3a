"""particle-lab against LAMMPS on the same 2D LJ box; the same as `particle-lab bench --vs-lammps`.

Usage: python benchmarks/vs_lammps.py [--sizes 10000,1000000] [--repeats 3] [--json]
Needs the optional extra: pip install -e ".[bench]" (LAMMPS and MPICH from PyPI).
"""

import sys

from lab.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "--vs-lammps", *sys.argv[1:]]))
