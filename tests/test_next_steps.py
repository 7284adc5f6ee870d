"""What a newcomer sees next: refusals that name the command to run, torque-limited runs that say
how hard the limit bit."""

import json
from pathlib import Path

from idapbc.cli import main

HEAVY = (Path(__file__).parent / "data" / "cart-pole-heavy.toml").read_text()


def _plain(tmp_path) -> str:
    """The cart-pole model file without its [design] tables."""
    keep, skip = [], False
    for line in HEAVY.splitlines():
        if line.startswith("["):
            skip = line.startswith("[design")
        if not skip:
            keep.append(line)
    path = tmp_path / "cartpole_plain.toml"
    path.write_text("\n".join(keep) + "\n")
    return str(path)


def test_a_model_without_a_design_names_idapbc_design(tmp_path, capsys):
    path = _plain(tmp_path)
    for cmd in ("simulate", "verify"):
        assert main([cmd, path]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and f"idapbc design {path} --out" in err, err


def test_a_torque_limited_run_prints_peak_input_and_clipped_fraction(capsys):
    assert main(["simulate", "acrobot", "--controller", "ida-pbc", "--u-max", "150", "--t1", "40"]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("input:"))
    assert main(["simulate", "acrobot", "--controller", "ida-pbc", "--u-max", "150", "--t1", "40", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)["inputs"]
    assert d["u_max"] == [150.0] and 0 < d["saturated_fraction"] < 1
    assert f"peak |u| {d['peak_abs_u']:.4g} (limit 150)" in line
    assert f"{100 * d['saturated_fraction']:.1f}% of the samples" in line
    assert "clips the input" in out  # the certificate's note names the clip, not a model mismatch alone
