"""The subject file's `flexibility:` section: validated like every other field; bad input is a
one-line error naming the file and field, exit code of InputError, no traceback."""
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from brace_cli.anatomy.subject import user_data_yaml, validate_subject
from brace_cli.errors import InputError

ROOT = Path(__file__).resolve().parent.parent
S1 = yaml.safe_load((ROOT / "subjects/S1.yaml").read_text())


def with_flex(flex):
    return dict(S1, flexibility=flex)


def test_shipped_subjects_carry_a_valid_flexibility():
    for p in sorted((ROOT / "subjects").glob("S*.yaml")):
        s = validate_subject(yaml.safe_load(p.read_text()), str(p))
        f = s["flexibility"]
        assert f["test"] == "side_bending" and f["side"] == s["curve"]["convex_side"]
        assert 0 < f["cobb_deg"] < s["curve"]["cobb_deg"]


def test_overcorrection_is_allowed_for_bending():
    s = validate_subject(with_flex({"test": "side_bending", "cobb_deg": -4.0, "side": "right"}))
    assert s["flexibility"]["cobb_deg"] == -4.0


BAD = [
    ({"test": "supine", "cobb_deg": -2.0}, "flexibility.cobb_deg", ">= 0"),
    ({"test": "traction", "cobb_deg": 10.0}, "flexibility.test", "supine|side_bending|fulcrum_bending"),
    ({"test": "side_bending", "cobb_deg": 10.0}, "flexibility.side", "required key is missing"),
    ({"test": "fulcrum_bending", "cobb_deg": 10.0, "side": "up"}, "flexibility.side", "right|left"),
    ({"test": "supine", "cobb_deg": "ten"}, "flexibility.cobb_deg", "expected a number"),
    ({"test": "supine"}, "flexibility.cobb_deg", "required key is missing"),
    ({"test": "supine", "cobb_deg": 10.0, "angle": 3}, "flexibility.angle", "unknown key"),
    ({"test": "supine", "cobb_deg": 10.0, "side": "left"}, "flexibility.side", "not used"),
]


@pytest.mark.parametrize("flex,field,text", BAD)
def test_bad_flexibility_names_the_field(flex, field, text):
    with pytest.raises(InputError) as e:
        validate_subject(with_flex(flex), "subj.yaml")
    msg = str(e.value)
    assert "subj.yaml" in msg and field in msg and text in msg and "\n" not in msg


@pytest.mark.parametrize("flex,field,text", [BAD[0], BAD[1], BAD[2]])
def test_bad_flexibility_cli_one_line_no_traceback(tmp_path, flex, field, text):
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(with_flex(flex)))
    r = subprocess.run([sys.executable, "-m", "brace_cli.cli", "mesh", str(p), "-o", str(tmp_path / "m.h5")],
                       capture_output=True, text=True)
    assert r.returncode == InputError.exit_code
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and text in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "m.h5").exists()


def test_user_data_subjects_take_it_and_export_keeps_it(tmp_path):
    """A user-data subject (no curve) takes flexibility: (its side and angle are checked by
    `brace calibrate` against the measured curve); export-subject writes it back out."""
    data = {"id": "U1", "height_cm": 160, "geometry": {"skin": "skin.stl", "landmarks": "lm.csv"},
            "flexibility": {"test": "side_bending", "cobb_deg": 12.0, "side": "left"}}
    s = validate_subject(data, str(tmp_path / "u.yaml"))
    assert s["flexibility"] == {"test": "side_bending", "cobb_deg": 12.0, "side": "left"}
    text = user_data_yaml(s, "opt.h5", "m", "skin.stl", "lm.csv")
    back = validate_subject(yaml.safe_load(text), str(tmp_path / "u.yaml"))
    assert back["flexibility"] == s["flexibility"]


@pytest.mark.parametrize("flex,text", [
    ({"test": "side_bending", "cobb_deg": 31.0, "side": "right"}, "expected less than the standing Cobb angle"),
    ({"test": "side_bending", "cobb_deg": 10.0, "side": "left"}, "expected the convex side right"),
])
def test_flexibility_against_the_measured_curve_at_calibrate(tmp_path, flex, text):
    """A bending angle not below the standing one, or a bend toward the concave side: the mesh
    is made, `brace calibrate` refuses in one line (exit 2), naming the field; no CAL file."""
    p = tmp_path / "S1.yaml"
    p.write_text(yaml.safe_dump(with_flex(flex)))
    cli = [sys.executable, "-m", "brace_cli.cli"]
    subprocess.run([*cli, "-q", "mesh", str(p), "-o", str(tmp_path / "m.h5"), "--pipeline",
                    str(ROOT / "pipelines/coarse.yaml")], check=True)
    r = subprocess.run([*cli, "calibrate", str(tmp_path / "m.h5"), "-o", str(tmp_path / "c.h5")],
                       capture_output=True, text=True)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == InputError.exit_code and len(lines) == 1, r.stderr
    assert "m.h5" in lines[0] and "flexibility." in lines[0] and text in lines[0]
    assert "Traceback" not in r.stderr and not (tmp_path / "c.h5").exists()
