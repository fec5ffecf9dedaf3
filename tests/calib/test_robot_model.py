"""Robot model files: the shipped HA06, validation errors naming file and field, round trips."""

import numpy as np
import pytest

from calib.errors import CalibError
from calib.kinematics import forward_points
from calib.robot_model import (
    ha06_nominal,
    ha06_real,
    load_robot_model,
    parse_robot_model,
    save_robot_model,
)

MINIMAL = """
format = "lvdt-robot"
version = 1
name = "two-link"

[[link]]
free = []

[[link]]
alpha_deg = 90.0
a_mm = 200.0
free = ["alpha", "a", "theta"]

[tool]
x_mm = 300.0
y_mm = 300.0
z_mm = 200.0
"""


def test_shipped_ha06_matches_the_papers_tables():
    nom, real = ha06_nominal(), ha06_real()
    assert nom.n_joints == real.n_joints == 6
    assert [link.alpha_deg for link in nom.links] == [0, 90, 0, 90, -90, 90]
    assert [link.alpha_deg for link in real.links] == [0, 90.2, 0.1, 89.9, -90.1, 90.2]
    assert [link.a_mm for link in real.links] == [0, 208, 560, 128, 1, 1]
    assert [link.d_mm for link in nom.links] == [0, 0, 0, 620, 0, 100]
    assert [link.theta_deg for link in real.links] == [0, 0.4, 0.2, 0.3, 0.3, -0.4]
    assert real.links[2].beta_deg == -0.3
    assert nom.tool.xyz_mm == real.tool.xyz_mm == (300.0, 300.0, 200.0)
    # Link row 1 is the base-to-joint-1 frame: zeros and held fixed.
    assert nom.links[0].free == () and nom.links[0].value("alpha") == 0
    # Joint limits are stated (not the +-180 default) for every joint.
    assert all(link.q_max_deg != 180.0 for link in nom.links)


def test_omitted_fields_default_to_zero_and_180():
    model = parse_robot_model(MINIMAL)
    assert model.links[0].a_mm == 0.0
    assert (model.links[0].q_min_deg, model.links[0].q_max_deg) == (-180.0, 180.0)
    assert model.links[1].free == ("alpha", "a", "theta")
    assert model.tool.free == ()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("alpha_deg = 90.0", "alpha_deg = 90.0\nalhpa_deg = 1.0"), r"link\[1\].*alhpa_deg"),
        (("a_mm = 200.0", 'a_mm = "200"'), r"link\[1\] \(joint 2\)\.a_mm: must be a number"),
        (('free = ["alpha", "a", "theta"]', 'free = ["alpha", "len"]'), r"\.free: unknown.*len"),
        (("x_mm = 300.0", "x_mm = nan"), r"tool\.x_mm: must be finite"),
        (('format = "lvdt-robot"', 'format = "urdf"'), "format: must be 'lvdt-robot'"),
        (("version = 1", "version = 2"), "version"),
        (("z_mm = 200.0", "z_mm = 200.0\ncolour = 1"), r"tool: unknown key\(s\) colour"),
        (('name = "two-link"', 'name = "two-link"\nrobot = 3'), "top level: unknown.*robot"),
        (("a_mm = 200.0", "a_mm = 200.0\nq_min_deg = 10.0\nq_max_deg = -10.0"), "q_min_deg"),
        (("[tool]", "[tool\n"), "not valid TOML"),
    ],
)
def test_bad_files_name_the_file_and_the_field(tmp_path, edit, message):
    path = tmp_path / "bad.toml"
    path.write_text(MINIMAL.replace(*edit, 1))
    with pytest.raises(CalibError, match=message) as info:
        load_robot_model(path)
    assert str(path) in str(info.value)


def test_missing_links_is_an_error():
    with pytest.raises(CalibError, match="link"):
        parse_robot_model('format = "lvdt-robot"\nversion = 1\n', source="x.toml")


def test_save_then_load_is_the_same_model_with_provenance_at_the_top(tmp_path):
    real = ha06_real()
    out = save_robot_model(
        real, tmp_path / "cal.toml", provenance={"source_logs": ["a.jsonl"], "rms_mm": 0.0123}
    )
    text = out.read_text()
    assert text.startswith("# Calibrated robot model")
    assert text.index("rms_mm") < text.index("[[link]]")
    back = load_robot_model(out)
    assert back.links == real.links and back.tool == real.tool and back.name == real.name
    assert back.provenance["source_logs"] == ["a.jsonl"]
    assert "written" in back.provenance
    # Same kinematics to the last bit: floats are written with full precision.
    q = np.random.default_rng(0).uniform(-2, 2, (4, 6))
    np.testing.assert_array_equal(forward_points(back, q), forward_points(real, q))
    # A saved file saves again to the same text (stable structure).
    again = save_robot_model(back, tmp_path / "again.toml")
    assert again.read_text() == text


def test_with_free_checks_field_names():
    model = ha06_nominal().with_free({2: ("d",)}, tool_free=("z",))
    assert model.links[1].free == ("d",) and model.tool.free == ("z",)
    with pytest.raises(CalibError, match="joint 2 free"):
        ha06_nominal().with_free({2: ("length",)})
