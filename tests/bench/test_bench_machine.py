"""The machine header every `plana3r bench` prints and writes into its JSON (CPU model + ISA flags)."""

from __future__ import annotations

import json
from pathlib import Path

from bench.machine import header_line, machine_info

XEON = """processor\t: 0
model name\t: Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz
flags\t\t: fpu sse2 avx avx2 fma avx512f avx512bw avx512_bf16 amx_bf16 amx_tile amx_int8 bmi2
processor\t: 1
model name\t: Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz
flags\t\t: fpu sse2 avx avx2 fma avx512f avx512bw avx512_bf16 amx_bf16 amx_tile amx_int8 bmi2
"""
EPYC = """processor\t: 0
model name\t: AMD EPYC
flags\t\t: fpu sse2 avx f16c fma bmi1 avx2 bmi2
"""


def test_flags_of_interest_from_cpuinfo() -> None:
    xeon = machine_info(XEON)
    assert xeon["cpu_model"] == "Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz"
    assert xeon["isa_flags"] == [
        "amx_bf16", "amx_int8", "amx_tile", "avx2", "avx512_bf16", "avx512bw", "avx512f", "fma",
    ]  # fmt: skip
    epyc = machine_info(EPYC)
    assert epyc["cpu_model"] == "AMD EPYC"
    assert epyc["isa_flags"] == ["avx2", "f16c", "fma"]  # no avx512*, no amx*
    line = header_line(epyc)
    assert line.startswith("CPU: AMD EPYC (") and "ISA: avx2 f16c fma" in line


def test_no_cpuinfo_still_names_something() -> None:
    info = machine_info("")
    assert info["isa_flags"] == [] and info["cpu_model"]
    assert "ISA: none of avx2/avx512/amx" in header_line(info)


def test_bench_planes_json_has_machine(tmp_path: Path) -> None:
    from plana3r_cli.main import main

    out = tmp_path / "planes.json"
    # the header is what is checked: a small scene (the default is 6000 primitives at 640x480)
    small = ["--primitives", "300", "--width", "160", "--height", "120"]
    rc = main(["bench", "planes", "--repeat", "1", "--no-baseline", *small, "--json", str(out)])
    assert rc == 0
    machine = json.loads(out.read_text())["machine"]
    assert machine == {**machine_info(), "load_average_1min": machine["load_average_1min"]}
