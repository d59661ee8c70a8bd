"""Calibration readers: ROS YAML and db.xml agree, SOURCES.md statistics are reproduced, errors name file and field."""

from pathlib import Path

import numpy as np
import pytest

from railcert.sensors.lidar.calibration import CalibrationError, load_calibration, read_db_xml, read_ros_yaml

FIXTURES = Path(__file__).resolve().parents[3] / "fixtures" / "velodyne"

# every per-laser float field the readers fill (one list, in railcert.sensors.lidar.calibration)
from railcert.sensors.lidar.calibration import _FLOAT_FIELDS as GEOMETRY_FIELDS  # noqa: E402


def test_sztaki_xml_and_yaml_agree_to_1e_12():
    yaml_cal = read_ros_yaml(FIXTURES / "64e_s2.1-sztaki.yaml")
    xml_cal = read_db_xml(FIXTURES / "64e_s2.1-sztaki.xml")
    assert yaml_cal.num_lasers == xml_cal.num_lasers == 64
    for name in GEOMETRY_FIELDS:
        np.testing.assert_allclose(getattr(xml_cal, name), getattr(yaml_cal, name), rtol=0, atol=1e-12, err_msg=name)
    assert xml_cal.distance_resolution_m == pytest.approx(yaml_cal.distance_resolution_m, abs=1e-15)
    np.testing.assert_array_equal(xml_cal.two_pt_correction_available, yaml_cal.two_pt_correction_available)
    # xml is in cm and degrees: spot-check the conversion on laser 0 (db.xml: rotCorrection_ -7.1559157 deg,
    # distCorrection_ 151.95264 cm, vertOffsetCorrection_ 19.548199 cm, focalDistance_ 1200 cm).
    assert xml_cal.rot_correction_rad[0] == pytest.approx(np.radians(-7.1559157), abs=1e-15)
    assert xml_cal.dist_correction_m[0] == pytest.approx(1.5195264, abs=1e-15)
    assert xml_cal.vert_offset_correction_m[0] == pytest.approx(0.19548199, abs=1e-15)
    assert xml_cal.focal_distance_m[0] == pytest.approx(12.0, abs=1e-12)


def test_sztaki_yaml_intensity_clamps_are_the_known_compacted_defect():
    """The YAML holds the xml's nonzero minIntensity_ values packed into lasers 0.. (fixtures/velodyne/SOURCES.md)."""
    yaml_cal = read_ros_yaml(FIXTURES / "64e_s2.1-sztaki.yaml")
    xml_cal = read_db_xml(FIXTURES / "64e_s2.1-sztaki.xml")
    nonzero = xml_cal.min_intensity[xml_cal.min_intensity != 0]
    assert not np.array_equal(yaml_cal.min_intensity, xml_cal.min_intensity)
    np.testing.assert_array_equal(yaml_cal.min_intensity[: len(nonzero)], nonzero)
    assert np.all(yaml_cal.min_intensity[len(nonzero) :] == 0)
    assert int(np.flatnonzero(xml_cal.max_intensity == 220)[0]) == 56
    assert int(np.flatnonzero(yaml_cal.max_intensity == 220)[0]) == len(nonzero)


def test_32db_xml_enabled_lasers_equal_the_yaml():
    xml_cal = read_db_xml(FIXTURES / "32db.xml")  # 64 px entries, 32 enabled
    yaml_cal = read_ros_yaml(FIXTURES / "32db.yaml")
    assert xml_cal.num_lasers == yaml_cal.num_lasers == 32
    for name in GEOMETRY_FIELDS:
        np.testing.assert_allclose(getattr(xml_cal, name), getattr(yaml_cal, name), rtol=0, atol=1e-12, err_msg=name)
    assert xml_cal == yaml_cal  # identical content digest, intensity clamps and resolution included


def test_utexas_dist_correction_statistics_match_sources_md():
    cal = load_calibration(FIXTURES / "64e_utexas.yaml")
    d = cal.dist_correction_m
    assert len(d) == 64
    assert d.mean() == pytest.approx(0.168906, abs=5e-7)
    assert np.std(d, ddof=1) == pytest.approx(0.065903, abs=5e-7)
    assert np.std(d, ddof=0) == pytest.approx(0.065386, abs=5e-7)
    assert cal.dist_correction_sample_std_m() == pytest.approx(0.065903, abs=5e-7)
    assert d.min() == pytest.approx(0.01, abs=1e-7) and d.max() == pytest.approx(0.32, abs=1e-7)
    assert d[:32].mean() == pytest.approx(0.167500, abs=5e-7)  # upper block
    assert d[32:].mean() == pytest.approx(0.170313, abs=5e-7)  # lower block
    # thesis §6.3.1.1: mu = 0.167422 m, sigma = 0.063108 m -> within 1.5 mm and 2.8 mm
    assert abs(d.mean() - 0.167422) < 0.0015 and abs(np.std(d, ddof=1) - 0.063108) < 0.0028


def test_sztaki_dist_correction_statistics_match_sources_md():
    cal = load_calibration(FIXTURES / "64e_s2.1-sztaki.yaml")
    assert cal.dist_correction_m.mean() == pytest.approx(1.397563, abs=5e-7)
    assert np.std(cal.dist_correction_m, ddof=1) == pytest.approx(0.087726, abs=5e-7)
    assert cal.dist_correction_x_m.mean() == pytest.approx(1.442089, abs=5e-7)
    assert cal.dist_correction_y_m.mean() == pytest.approx(1.451598, abs=5e-7)


@pytest.mark.parametrize(
    "name, low_deg, high_deg",
    [
        ("64e_utexas.yaml", -24.711, 2.021),
        ("64e_s2.1-sztaki.yaml", -24.845, 4.970),
        ("32db.yaml", -30.67, 10.67),
        ("VLP16db.yaml", -15.0, 15.0),
    ],
)
def test_vertical_angle_spans(name, low_deg, high_deg):
    cal = load_calibration(FIXTURES / name)
    degrees = np.degrees(cal.vert_correction_rad)
    assert degrees.min() == pytest.approx(low_deg, abs=5e-4)
    assert degrees.max() == pytest.approx(high_deg, abs=5e-4)


def test_nominal_tables_have_no_corrections():
    for name in ("32db.yaml", "VLP16db.yaml"):
        cal = load_calibration(FIXTURES / name)
        for field in ("rot_correction_rad", "dist_correction_m", "vert_offset_correction_m", "horiz_offset_correction_m"):
            assert np.all(getattr(cal, field) == 0), (name, field)
    vlp = load_calibration(FIXTURES / "VLP16db.yaml")
    np.testing.assert_allclose(np.degrees(vlp.vert_correction_rad[:4]), [-15, 1, -13, 3], atol=1e-12)


def test_ring_orders_lasers_by_elevation():
    cal = load_calibration(FIXTURES / "64e_utexas.yaml")
    order = np.argsort(cal.ring)
    assert np.all(np.diff(cal.vert_correction_rad[order]) >= 0)
    assert sorted(cal.ring.tolist()) == list(range(64))


def test_arrays_are_read_only_and_hashable():
    cal = load_calibration(FIXTURES / "VLP16db.yaml")
    with pytest.raises(ValueError):
        cal.vert_correction_rad[0] = 1.0
    assert hash(cal) == hash(load_calibration(FIXTURES / "VLP16db.yaml"))


def _write(tmp_path, text, name="bad.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


LASER = "  - {laser_id: 0, rot_correction: 0.0, vert_correction: 0.1, dist_correction: 0.2}\n"


def test_yaml_unknown_laser_field_names_file_field_and_allowed_set(tmp_path):
    path = _write(tmp_path, "lasers:\n  - {laser_id: 0, rot_correction: 0.0, vert_corection: 0.1, dist_correction: 0.2}\n")
    with pytest.raises(CalibrationError) as info:
        read_ros_yaml(path)
    message = str(info.value)
    assert str(path) in message and "lasers[0]" in message and "vert_corection" in message and "vert_correction" in message


def test_yaml_missing_required_field(tmp_path):
    path = _write(tmp_path, "lasers:\n  - {laser_id: 0, rot_correction: 0.0, dist_correction: 0.2}\n")
    with pytest.raises(CalibrationError, match=r"lasers\[0\] is missing required field 'vert_correction'"):
        read_ros_yaml(path)


def test_yaml_bad_value_and_counts(tmp_path):
    with pytest.raises(CalibrationError, match=r"lasers\[0\]\.vert_correction must be a number, got 'up'"):
        read_ros_yaml(_write(tmp_path, "lasers:\n  - {laser_id: 0, rot_correction: 0, vert_correction: up, dist_correction: 0}\n"))
    with pytest.raises(CalibrationError, match="'num_lasers' is 2 but 'lasers' has 1 entries"):
        read_ros_yaml(_write(tmp_path, "num_lasers: 2\nlasers:\n" + LASER))
    with pytest.raises(CalibrationError, match="duplicated ids \\[0\\]"):
        read_ros_yaml(_write(tmp_path, "lasers:\n" + LASER + LASER))
    with pytest.raises(CalibrationError, match="unknown top-level field"):
        read_ros_yaml(_write(tmp_path, "laser:\n" + LASER))
    with pytest.raises(CalibrationError, match="unknown calibration file extension '.txt'"):
        load_calibration(tmp_path / "cal.txt")


def test_xml_errors_name_the_field(tmp_path):
    text = (FIXTURES / "32db.xml").read_text().replace("<vertCorrection_>-30.67</vertCorrection_>", "<vertCorrection_>x</vertCorrection_>", 1)
    path = _write(tmp_path, text, "bad.xml")
    with pytest.raises(CalibrationError, match="field 'vertCorrection_' is not a number"):
        read_db_xml(path)
    with pytest.raises(CalibrationError, match="missing element 'DB'"):
        read_db_xml(_write(tmp_path, "<root/>", "empty.xml"))


_LASER = "{laser_id: 0, rot_correction: 0, vert_correction: 0, dist_correction: 0"


@pytest.mark.parametrize("text, message", [
    (f"lasers: [{_LASER}}}]\n1: 2\nfoo: 3\n", r"unknown top-level field\(s\) \[1, 'foo'\]"),
    (f"lasers: [{_LASER}, 1: 2, foo: 3}}]\n", r"lasers\[0\] has unknown field\(s\) \[1, 'foo'\]"),
    ("lasers: " + "[" * 5000 + "]" * 5000 + "\n", "nested too deeply for a calibration file"),
    ("lasers: [{laser_id: 99999999999999999999999, rot_correction: 0, vert_correction: 0, dist_correction: 0}]\n",
     r"lasers\[0\]\.laser_id must be an integer in \["),
    (f"lasers: [{_LASER}, max_intensity: 99999999999999999999999}}]\n", r"max_intensity must be an integer in \["),
    ("lasers: [{laser_id: 0, rot_correction: " + "9" * 400 + ", vert_correction: 0, dist_correction: 0}]\n",
     r"rot_correction must be finite"),
    (b"\xff\xfe lasers", "not UTF-8 text"),
], ids=["mixed-top-keys", "mixed-laser-keys", "deep", "huge-id", "huge-intensity", "huge-number", "not-utf8"])
def test_odd_yaml_is_a_calibration_error(tmp_path, text, message):
    """Whatever the file holds, read_ros_yaml says what is wrong as a CalibrationError (never TypeError & co.)."""
    path = tmp_path / "odd.yaml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(CalibrationError, match=message):
        read_ros_yaml(path)
