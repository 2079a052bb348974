"""benchmarks/bench_shapes.py times the shapes it is given and rejects malformed ones."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "bench_shapes.py"


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(SCRIPT), "--repeats", "1", "--threads", "1",
                           "--samples", "2", *args], capture_output=True, text=True,
                          timeout=600, cwd=ROOT)


def test_each_shape_is_built_with_its_overrides_and_timed_beside_the_reference() -> None:
    res = _run("--shape", "two=n_blocks=2,latent_dim=8,latent_block=1", "--shape", "same=")
    assert res.returncode == 0, res.stderr[-2000:]
    lines = {ln.split()[0]: ln for ln in res.stdout.splitlines()[1:]}
    assert set(lines) == {"reference", "two", "same"}
    assert "x1.00" in lines["reference"]
    # the reference's shapes (version 4) and a random model of the defaults have the same size
    assert lines["same"].split()[-2] == lines["reference"].split()[-2] == "592647"
    assert int(lines["two"].split()[-2]) < 592647
    assert "decode=" in lines["two"] and "encode=" in lines["two"]


def test_a_malformed_or_invalid_shape_is_an_error_that_names_it() -> None:
    for shape, said in (("nolabel", "expected LABEL=KEY=VALUE"),
                        ("a=n_blocks", "--shape a: --set 'n_blocks': expected KEY=VALUE"),
                        ("a=n_blocks=three", "VgigaCvaeConfig.n_blocks: expected an integer"),
                        ("a=colour=1", "--shape a: VgigaCvaeConfig: unknown key(s) ['colour']"),
                        ("a=latent_block=9", "--shape a: VgigaCvaeConfig.latent_block must be in")):
        res = _run("--shape", shape)
        assert res.returncode == 2, (shape, res.stdout)
        assert said in res.stderr, (shape, res.stderr[-500:])
