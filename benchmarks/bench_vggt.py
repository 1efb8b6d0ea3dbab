"""VGGT speed and memory benchmark; the same as `vggtface bench vggt ARGS`.

    python benchmarks/bench_vggt.py --preset vggt-1b --views 2 4 --device cpu --json out.json
"""

import sys

from vggtface.bench.vggt import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
