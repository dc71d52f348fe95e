#!/usr/bin/env python3
"""What the shipped kernel cache costs: kernels compiled for numba's portable CPU against this CPU's.

    python bench/bench_portable_kernels.py [--graph G.npz] [--rounds 3] [--steps 300] [--json out.json]

The linux-x64 extension ships kernels compiled for portable CPUs (see
``opd_core/kernel_cache.py``), and a fresh install runs those. One fresh numba cache is filled
per ``--cpus`` entry (a numba CPU name with no extra features, or ``native``: this CPU's own);
then, alternating (A B C A B C, one process each):

- ``bench-step`` on the graph (default: ``bunny_10k`` of ``../shared/peers`` converted with its
  ``to_opd_graph.py``, else a 10k bunny generated here), stiffness 0.5, self-collision off: the
  median step time;
- a bake of ``examples/bunny_drop.toml`` (12 frames), whose PC2 bytes must be the same both ways
  (the project's promise of bit-identical output across runs).

Numbers only: nothing is asserted (the PC2 comparison is printed).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PEERS = ROOT.parent / "shared" / "peers"


def _env(cache: Path, cpu: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES")}
    env["NUMBA_CACHE_DIR"] = str(cache)
    env["PYTHONPATH"] = str(ROOT)
    if cpu != "native":
        env["NUMBA_CPU_NAME"] = cpu
        env["NUMBA_CPU_FEATURES"] = ""  # only what the CPU name implies
    return env


def _graph(tmp: Path, given: Path | None) -> Path:
    if given is not None:
        return given
    out = tmp / "bunny_10k_opd.npz"
    if (PEERS / "to_opd_graph.py").exists():
        subprocess.run([sys.executable, str(PEERS / "to_opd_graph.py"), str(PEERS / "bunny_10k.npz"), str(out)],
                       check=True, cwd=PEERS, capture_output=True)
        return out
    subprocess.run([sys.executable, "-m", "opd_core", "generate", str(ROOT / "tests" / "data" / "bunny.ply"),
                    "-o", str(out), "--num-candidate-centers", "10000"], check=True, cwd=ROOT)
    return out


def step_ms(graph: Path, env: dict[str, str], steps: int) -> float:
    proc = subprocess.run([sys.executable, "-m", "opd_core", "bench-step", str(graph), "--steps", str(steps),
                           "--stiffness", "0.5", "--self-collision", "off"], env=env, cwd=ROOT,
                          capture_output=True, text=True, check=True)
    return 1e3 * float(json.loads(proc.stdout[proc.stdout.index("{"):])["seconds_per_step"])


def bake_digest(env: dict[str, str], out: Path) -> str:
    subprocess.run([sys.executable, "-m", "opd_core", "bake", str(ROOT / "examples" / "bunny_drop.toml"), "-o",
                    str(out), "--frames", "12"], env=env, cwd=ROOT, capture_output=True, check=True)
    return hashlib.sha256((out / "bunny.pc2").read_bytes()).hexdigest()[:16]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--graph", type=Path, default=None)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--cpus", nargs="+", default=["generic", "x86-64-v3", "native"],
                        help="numba CPU names to compare (native: this CPU's own)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="opd-portable-") as tmp_name:
        tmp = Path(tmp_name)
        graph = _graph(tmp, args.graph)
        envs = {cpu: _env(tmp / f"cache-{cpu}", cpu) for cpu in args.cpus}
        digests = {}
        for kind, env in envs.items():  # fills the caches (compiles) and bakes once
            digests[kind] = bake_digest(env, tmp / f"bake-{kind}")
            step_ms(graph, env, 10)
        times: dict[str, list[float]] = {k: [] for k in envs}
        for _ in range(args.rounds):
            for kind, env in envs.items():
                times[kind].append(step_ms(graph, env, args.steps))
        med = {k: statistics.median(v) for k, v in times.items()}
        base = med.get("native", min(med.values()))
        for kind in envs:
            print(f"{kind:>10}: step {med[kind]:.2f} ms on {graph.name} ({med[kind] / base:.2f}x native; runs "
                  f"{', '.join(f'{t:.2f}' for t in times[kind])}); bunny_drop 12 frames PC2 {digests[kind]}")
        same = len(set(digests.values())) == 1
        print(f"PC2 {'identical' if same else 'DIFFERENT'} across {', '.join(envs)}")
        if args.json:
            args.json.write_text(json.dumps({"times_ms": times, "median_ms": med, "pc2": digests}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
