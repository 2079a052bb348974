"""Load and verify a model version in a child process, under a deadline and a memory bound.

The model repository is a volume every replica reads, so a version folder is input from
outside: a config that passes every range check could still make loading or the sanity
detect slow or large in a way no static check foresees. The server therefore first runs
`vgiga.checkpoint.load_model_version` and `verify()` in a fresh Python process
(`python -m vgiga_service.loadguard`) whose address space is capped with RLIMIT_AS and
which is killed when the deadline passes; only a version that passed there is loaded in
the server. Whatever the child does, the server's memory and its event loop are not
touched, and the lock held meanwhile is that one model's (the repository locks per model).

The child prints one JSON line, {"ok": true, "digest": ...} or {"ok": false, "reason":
...}; a child that dies (killed by the kernel, out of memory before it could answer) is
reported with its exit status and the tail of its error output.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path


class LoadRefusedError(RuntimeError):
    """The child refused the version, ran out of its time or memory, or died."""


@dataclass(frozen=True)
class LoadLimits:
    """`timeout_s`: wall-clock seconds for the child (start, import, load, verify);
    `memory_mb`: its address-space limit (RLIMIT_AS), MiB. Measured on the 2-core
    machine: a shipped version's check takes ~3-6 s and peaks at ~1.3 GiB of address
    space (torch's libraries and thread stacks, not the weights)."""

    timeout_s: float = 60.0
    memory_mb: int = 4096


def _tail(text: str, n: int = 600) -> str:
    text = text.strip()
    return text if len(text) <= n else "..." + text[-n:]


def check_in_child(path: Path, limits: LoadLimits) -> dict:
    """Run the child on `path`; returns its answer, raises LoadRefusedError with the reason."""
    cmd = [sys.executable, "-m", "vgiga_service.loadguard", "--memory-mb",
           str(limits.memory_mb), "--cpu-s", str(math.ceil(limits.timeout_s) + 1), str(path)]
    # One intra-op thread: the check must not take the cores the serving worker uses.
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)  # a terminal's Ctrl-C is the server's
    try:
        out, err = proc.communicate(timeout=limits.timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise LoadRefusedError(f"loading and verifying did not finish within {limits.timeout_s:g} "
                          "s (VGIGA_LOAD_TIMEOUT_S); the check was stopped") from None
    answer = None
    for line in reversed(out.splitlines()):
        if line.startswith("{"):
            try:
                answer = json.loads(line)
            except json.JSONDecodeError:
                continue
            break
    if answer is None:
        rc = proc.returncode
        how = (f"was killed by signal {signal.Signals(-rc).name}" if rc < 0
               else f"exited with status {rc}")
        memory = any(s in err for s in ("MemoryError", "allocate memory", "failed to map"))
        hint = (f" (it ran out of its memory bound of {limits.memory_mb} MiB, "
                "VGIGA_LOAD_MEMORY_MB)" if memory else "")
        raise LoadRefusedError(f"the load check {how} after {time.monotonic() - t0:.1f} s"
                          f"{hint}: {_tail(err) or 'no output'}")
    if not answer.get("ok"):
        raise LoadRefusedError(str(answer.get("reason")))
    return answer


def _limit(memory_mb: int, cpu_s: int) -> None:
    """Cap the address space, and the CPU time too: a child whose server died without
    killing it (the deadline is the server's) ends by SIGXCPU."""
    cap = memory_mb * 1024 * 1024
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    resource.setrlimit(resource.RLIMIT_CPU, (cpu_s, cpu_s + 1))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))


def _child(path: Path, memory_mb: int, cpu_s: int) -> dict:
    _limit(memory_mb, cpu_s)  # before torch is imported: its libraries count too
    try:
        from vgiga.checkpoint import CheckpointError, load_model_version

        try:
            model = load_model_version(path, strict_files=True)
            model.verify()
        except CheckpointError as exc:
            return {"ok": False, "reason": exc.reason}
        return {"ok": True, "digest": model.digest}
    except Exception as exc:  # reported as the version's rejection, with the cause
        # MemoryError; torch's "DefaultCPUAllocator: can't allocate memory"; a library
        # that could not be mapped into the capped address space
        text = f"{type(exc).__name__}: {exc}"
        if isinstance(exc, MemoryError) or "allocate" in text or "failed to map" in text:
            return {"ok": False, "reason": f"loading and verifying ran out of the memory "
                    f"bound of {memory_mb} MiB (VGIGA_LOAD_MEMORY_MB): {text[:300]}"}
        return {"ok": False, "reason": text}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vgiga_service.loadguard",
                                 description="Load and verify one model version folder.")
    ap.add_argument("--memory-mb", type=int, required=True)
    ap.add_argument("--cpu-s", type=int, required=True)
    ap.add_argument("path", type=Path)
    args = ap.parse_args(argv)
    print(json.dumps(_child(args.path, args.memory_mb, args.cpu_s)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
