"""The command line refuses out-of-range settings with the allowed range instead of clamping
them (issue 15 item 7); parsing needs no bpy."""

import pytest

from simplex_deform import cli


@pytest.mark.parametrize(("option", "value", "allowed"), [
    ("--joint-blend", "0.9", "0 to 0.5"),
    ("--joint-blend", "-0.1", "0 to 0.5"),
    ("--limb-blend", "4.5", "0 to 4"),
    ("--beta", "-3", "0 or more"),
    ("--bone-follow", "-1", "0 to 1000"),
    ("--bone-follow", "1e22", "0 to 1000"),  # a new user's value: the factorisation failed
    ("--solve-vertices", "-5", "0 to 2147483647"),
    ("--solve-vertices", "2147483648", "0 to 2147483647"),  # past Blender's 32-bit property
])
def test_out_of_range_values_are_refused_with_the_range(capsys, option, value, allowed):
    with pytest.raises(SystemExit) as done:
        cli.main(["bind", "rig.glb", "--out", "x.blend", option, value])
    assert done.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("simplex_deform: error:") and option in err[0]
    assert f"{value} is outside the allowed range, {allowed}" in err[0]


@pytest.mark.parametrize(("option", "value", "allowed"), [
    ("--beta", "nan", "0 or more"),
    ("--beta", "inf", "0 or more"),
    ("--bone-follow", "inf", "0 to 1000"),
])
def test_values_that_are_not_finite_are_refused_as_such(capsys, option, value, allowed):
    """A new user's check: "inf is outside the allowed range, 0 or more" read oddly."""
    with pytest.raises(SystemExit) as done:
        cli.main(["bind", "rig.glb", "--out", "x.blend", option, value])
    assert done.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{value} is not a finite number ({allowed})" in err[0], err


def test_values_in_range_and_at_the_ends_are_taken():
    for value in ("0", "0.25", "0.5"):
        args = cli.parser().parse_args(["bind", "r.glb", "--out", "x.blend", "--joint-blend",
                                        value, "--beta", value])
        assert args.joint_blend == float(value) and args.beta == float(value)
    assert cli.parser().parse_args(["bind", "r.glb", "--out", "x.blend", "--beta", "1e3"]).beta \
        == 1000.0
