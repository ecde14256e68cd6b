"""``clmpc run`` and ``clmpc plants`` with the shipped plants: a length error names the plant
in one line (exit status 2), the listing shows every shipped plant with its basis."""

from __future__ import annotations

from clmpc_app.cli.command import main


def test_the_cli_names_the_plant_in_a_length_error(capsys):
    assert main(["run", "paper", "--set", "plant.model=wing_rock_elzebda",
                 "--set", "plant.W=[1,2,3,4,5,6]"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: plant.W has 6 entries for wing_rock_elzebda, which has 5 weights on "
                   "[φ, φ′, |φ|φ′, |φ′|φ′, φ³]"]


def test_clmpc_plants_lists_the_shipped_plants(capsys):
    assert main(["plants"]) == 0
    out = capsys.readouterr().out
    for name, basis in (("wing_rock_chowdhary", "[1, φ, p, |φ|p, |p|p, φ³]"),
                        ("wing_rock_elzebda", "[φ, φ′, |φ|φ′, |φ′|φ′, φ³]"),
                        ("wing_rock_tarn_hsu", "[φ, φ′, φ²φ′, φφ′², φ³]")):
        assert name in out and f"basis {basis}" in out
    assert "J. Aircraft 26(8), 1989" in out and "American Control Conference, 1993" in out
    assert 'plant.model = "path/to/my_plant.py:MyPlant"' in out
