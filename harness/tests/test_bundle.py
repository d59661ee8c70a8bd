"""Audit bundles: write, verify offline, detect every kind of tampering (railcert.harness.bundle).

One real two-case campaign per module (a pass and a fail of the shipped person-on-track scenario); each
test bundles or tampers with copies of it.
"""

import argparse
import json
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from railcert.harness import bundle
from railcert.harness.bundle import (LOCK_NAME, MANIFEST_NAME, SIGNATURE_NAME, BundleError, BundleReadError,
                                     keygen, pack_members, read_bundle_members, replay_draw, verify_bundle,
                                     write_bundle)
from railcert.harness.campaign import run_campaign
from railcert.harness.errors import RailcertError
from railcert.harness.loop.fmu_build import fmu_identity
from railcert.harness.rundir import RunLock, seal_record

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = "scenarios/person_on_track.yaml"
PASSING, FAILING = "578de1a71a07", "5ed53d80d40a"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A finished two-case run with its PDF report (the scenario and calibration paths in its manifest are
    relative to ROOT)."""
    out = tmp_path_factory.mktemp("run") / "pot"
    before = os.getcwd()
    os.chdir(ROOT)
    try:
        summary = run_campaign(SCENARIO, out_dir=out, workers=1, case_ids=[PASSING, FAILING], progress=None,
                               pdf=True)
    finally:
        os.chdir(before)
    assert (summary.passed, summary.failed, summary.crashed) == (1, 1, 0)
    return out


@pytest.fixture(scope="module")
def bundle_path(run_dir, tmp_path_factory):
    """The run's bundle, its tool validation produced while bundling (the run directory has none)."""
    assert not (run_dir / "tool_validation").exists()
    return write_bundle(run_dir, tmp_path_factory.mktemp("bundle") / "pot.tar.zst", base_dir=ROOT)


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    return keygen(tmp_path_factory.mktemp("keys") / "signer")


@pytest.fixture(scope="module")
def signed_path(run_dir, keys, tmp_path_factory):
    return write_bundle(run_dir, tmp_path_factory.mktemp("signed") / "pot.zip", sign_key=keys[0], base_dir=ROOT)


def repacked(members, tmp_path, *, rehash=(), name="tampered.tar.zst"):
    """``members`` as a bundle; the members named in ``rehash`` get their MANIFEST.json hashes updated."""
    members = dict(members)
    if rehash:
        manifest = json.loads(members[MANIFEST_NAME])
        for member in rehash:
            manifest["members"][member] = bundle._sha256(members[member])
        members[MANIFEST_NAME] = bundle._json_bytes(manifest)
    return pack_members(members, tmp_path / name)


def flipped(data: bytes) -> bytes:
    middle = len(data) // 2
    return data[:middle] + bytes([data[middle] ^ 0x01]) + data[middle + 1:]


def named(report, file, what=None):
    return [m for m in report.mismatches if m.file == file and (what is None or what in m.what)]


def verify_args(*argv):
    parser = argparse.ArgumentParser()
    bundle.add_arguments_verify(parser)
    return parser.parse_args([str(a) for a in argv])


# --- the bundle ----------------------------------------------------------------------------------------

def test_bundle_holds_the_evidence_and_hashes_every_member(run_dir, bundle_path):
    members = read_bundle_members(bundle_path)
    manifest = json.loads(members[MANIFEST_NAME])
    run_manifest = json.loads((run_dir / "manifest.json").read_text())
    expected = {"manifest.json", "run.json", "cases.parquet", f"cases/{PASSING}.json", f"cases/{FAILING}.json",
                "results.parquet", "timings.parquet", "junit.xml", "report.html", "report.pdf", LOCK_NAME,
                "scenario/person_on_track.yaml", "scenario/common/branch_line.yaml",
                "inputs/calibration/fixtures/velodyne/64e_utexas.yaml",
                "tool_validation/tool_validation.json", "tool_validation/tool_validation.html",
                f"artefacts/{FAILING}/birdseye.json", f"artefacts/{FAILING}/birdseye.png"}
    assert set(members) == expected | {MANIFEST_NAME}
    assert manifest["format"] == "railcert-audit-bundle" and manifest["format_version"] == 1
    assert manifest["document_id"] == run_manifest["document_id"]
    assert manifest["scenario"] == "scenario/person_on_track.yaml"
    assert manifest["members"] == {name: bundle._sha256(data) for name, data in members.items()
                                   if name != MANIFEST_NAME}
    # the scenario exactly as read, and every run file as the run wrote it
    assert members["scenario/common/branch_line.yaml"] == (ROOT / "scenarios/common/branch_line.yaml").read_bytes()
    for name in run_manifest["files"]:
        assert members[name] == (run_dir / name).read_bytes()
    lock = json.loads(members[LOCK_NAME])
    assert lock["distributions"]["railcert"] == run_manifest["identity"]["railcert_version"]


def test_untampered_bundle_verifies_unsigned(bundle_path, capsys):
    assert bundle.main_verify(verify_args(bundle_path, "--replay", "0")) == 0
    out = capsys.readouterr().out
    assert "signature: unsigned" in out
    assert "expansion: 2 bundled cases re-expanded" in out
    assert "records: 2 results rows compared" in out
    assert out.rstrip().endswith("verdict: VERIFIED")


def test_same_run_gives_the_same_bytes(run_dir, bundle_path, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    # the tool validation of a run directory is taken as it is: the bytes no longer depend on its timings
    (copy / "tool_validation").mkdir()
    for name, data in read_bundle_members(bundle_path).items():
        if name.startswith("tool_validation/"):
            (copy / name).write_bytes(data)
    for suffix in ("tar.zst", "zip"):
        first = write_bundle(copy, tmp_path / f"a.{suffix}", base_dir=ROOT).read_bytes()
        second = write_bundle(copy, tmp_path / f"b.{suffix}", base_dir=ROOT).read_bytes()
        assert first == second
    assert (tmp_path / "a.tar.zst").read_bytes() == bundle_path.read_bytes()
    assert verify_bundle(tmp_path / "a.zip", replay=0).exit_code == 0


# --- tampering ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("member", ["scenario/person_on_track.yaml", "scenario/common/branch_line.yaml",
                                    "cases.parquet", f"cases/{FAILING}.json", "results.parquet", "report.html",
                                    "report.pdf", "tool_validation/tool_validation.json",
                                    LOCK_NAME, "inputs/calibration/fixtures/velodyne/64e_utexas.yaml"])
def test_a_flipped_byte_in_any_member_is_named(bundle_path, tmp_path, member, capsys):
    members = read_bundle_members(bundle_path)
    members[member] = flipped(members[member])
    tampered = repacked(members, tmp_path)
    report = verify_bundle(tampered, replay=0)
    assert report.exit_code == 1
    [mismatch] = named(report, member, "content changed")
    assert mismatch.bundled == json.loads(members[MANIFEST_NAME])["members"][member]
    assert mismatch.found == bundle._sha256(members[member])
    assert bundle.main_verify(verify_args(tampered, "--replay", "0")) == 1
    assert f"mismatch: {member}: content changed" in capsys.readouterr().out


@pytest.mark.parametrize("member", ["scenario/person_on_track.yaml", f"cases/{PASSING}.json", "results.parquet",
                                    "cases.parquet", "manifest.json", LOCK_NAME])
def test_a_garbled_member_rehashed_is_a_mismatch_not_a_crash(bundle_path, tmp_path, member):
    """Invalid UTF-8 at the start and MANIFEST.json re-hashed: the member's content checks name it, one line
    each."""
    members = read_bundle_members(bundle_path)
    members[member] = b"\xff\xfe" + members[member][5:]
    report = verify_bundle(repacked(members, tmp_path, rehash=[member]), replay=0)
    assert report.exit_code == 1
    assert any(m.file == member for m in report.mismatches)
    assert all("\n" not in str(m) for m in report.mismatches)


def test_a_removed_member_is_named(bundle_path, tmp_path):
    members = read_bundle_members(bundle_path)
    del members[f"cases/{PASSING}.json"]
    report = verify_bundle(repacked(members, tmp_path), replay=0)
    assert report.exit_code == 1
    assert named(report, f"cases/{PASSING}.json", "missing: MANIFEST.json lists it")


def test_a_member_dropped_from_bundle_and_manifest_is_named(bundle_path, tmp_path):
    """report.html removed and its MANIFEST.json entry too: the run's own manifest still lists it."""
    members = read_bundle_members(bundle_path)
    del members["report.html"]
    manifest = json.loads(members[MANIFEST_NAME])
    del manifest["members"]["report.html"]
    members[MANIFEST_NAME] = bundle._json_bytes(manifest)
    report = verify_bundle(pack_members(members, tmp_path / "t.tar.zst"), replay=0)
    [mismatch] = report.mismatches
    assert mismatch.file == "report.html" and "the run's manifest.json lists it" in mismatch.what


def test_a_replaced_calibration_file_is_named_against_the_run(bundle_path, tmp_path):
    """The calibration file changed and MANIFEST.json re-hashed: it differs from what the run read."""
    members = read_bundle_members(bundle_path)
    name = "inputs/calibration/fixtures/velodyne/64e_utexas.yaml"
    members[name] += b"# replaced\n"
    report = verify_bundle(repacked(members, tmp_path, rehash=[name]), replay=0)
    [mismatch] = report.mismatches
    assert mismatch.file == name and "identity.calibration_files" in mismatch.what
    assert mismatch.found == bundle._sha256(members[name])


def test_an_environment_other_than_the_lock_is_stated(bundle_path, tmp_path):
    """numpy's locked version changed (MANIFEST.json re-hashed): the lock disagrees with the run's identity
    (a mismatch), and the installed numpy differs from the lock (stated)."""
    members = read_bundle_members(bundle_path)
    lock = json.loads(members[LOCK_NAME])
    installed = lock["distributions"]["numpy"]
    lock["distributions"]["numpy"] = "1.0.0"
    members[LOCK_NAME] = bundle._json_bytes(lock)
    report = verify_bundle(repacked(members, tmp_path, rehash=[LOCK_NAME]), replay=0)
    [mismatch] = report.mismatches
    assert (mismatch.file, mismatch.column, mismatch.bundled, mismatch.found) == (LOCK_NAME, "numpy", "1.0.0",
                                                                                  installed)
    [note] = [n for n in report.notes if "differs from environment.lock.json" in n]
    assert f"numpy locked=1.0.0 installed={installed}" in note
    assert "note: installed railcert and every result-producing distribution match" in \
        verify_bundle(bundle_path, replay=0).render()


def test_an_added_member_is_named(bundle_path, tmp_path):
    members = read_bundle_members(bundle_path)
    members["cases/000000000000.json"] = b"{}\n"
    report = verify_bundle(repacked(members, tmp_path), replay=0)
    assert report.exit_code == 1
    [mismatch] = report.mismatches
    assert mismatch.file == "cases/000000000000.json" and "added" in mismatch.what


def test_an_edited_verdict_in_results_is_caught_by_records_and_replay(bundle_path, tmp_path):
    """results.parquet rewritten with the failing case passed, MANIFEST.json re-hashed: the record comparison
    and the replay still catch it."""
    members = read_bundle_members(bundle_path)
    table = pq.read_table(pa.BufferReader(members["results.parquet"]))
    rows = table.to_pylist()
    for row in rows:
        if row["case_id"] == FAILING:
            assert row["passed"] is False
            row["passed"] = True
    sink = pa.BufferOutputStream()
    pq.write_table(pa.Table.from_pylist(rows, schema=table.schema), sink, compression="zstd")
    members["results.parquet"] = sink.getvalue().to_pybytes()
    report = verify_bundle(repacked(members, tmp_path, rehash=["results.parquet"]), replay="all")
    assert report.exit_code == 1
    assert not named(report, "results.parquet", "content changed")  # the member hashes agree
    assert named(report, "results.parquet", "differs from the run's manifest.json files entry")
    [record] = named(report, "results.parquet", "differs from the case record")
    assert (record.case, record.column, record.bundled, record.found) == (FAILING, "passed", True, False)
    [replayed] = named(report, "results.parquet", "replayed verdict differs")
    assert (replayed.case, replayed.column, replayed.bundled, replayed.found) == (FAILING, "passed", True, False)
    assert sorted(report.replayed) == sorted([PASSING, FAILING])
    assert (report.verdicts_agree, report.values_agree) == (1, 2)
    assert f"mismatch: results.parquet: case {FAILING}: column passed: replayed verdict differs " \
           "(bundled=True, found=False)" in report.render()


def test_an_edited_verdict_in_a_case_record_is_named(bundle_path, tmp_path):
    """The record re-sealed with its own checksum and MANIFEST.json re-hashed: results.parquet disagrees."""
    members = read_bundle_members(bundle_path)
    name = f"cases/{FAILING}.json"
    record = json.loads(members[name])
    del record["sha256"]
    assert record["row"]["outcome_REQ-OD-001"] == "failed"
    record["row"]["outcome_REQ-OD-001"] = "passed"
    members[name] = seal_record(record)
    report = verify_bundle(repacked(members, tmp_path, rehash=[name]), replay=0)
    assert report.exit_code == 1
    [mismatch] = named(report, "results.parquet", "differs from the case record")
    assert (mismatch.case, mismatch.column, mismatch.bundled, mismatch.found) == (
        FAILING, "outcome_REQ-OD-001", "failed", "passed")
    assert named(report, name, "differs from the run's manifest.json files entry")


def test_a_case_record_edited_without_its_seal_is_named(bundle_path, tmp_path):
    members = read_bundle_members(bundle_path)
    name = f"cases/{PASSING}.json"
    members[name] = members[name].replace(b'"passed":true', b'"passed":false', 1)
    report = verify_bundle(repacked(members, tmp_path, rehash=[name]), replay=0)
    [mismatch] = named(report, name, "does not match its sha256 checksum")
    assert mismatch.case == PASSING


def test_edited_parameters_are_caught_by_re_expansion(bundle_path, tmp_path):
    members = read_bundle_members(bundle_path)
    table = pq.read_table(pa.BufferReader(members["cases.parquet"]))
    rows = table.to_pylist()
    for row in rows:
        if row["case_id"] == FAILING:
            row["speed_kmh"] = 40
    sink = pa.BufferOutputStream()
    pq.write_table(pa.Table.from_pylist(rows, schema=table.schema), sink)
    members["cases.parquet"] = sink.getvalue().to_pybytes()
    report = verify_bundle(repacked(members, tmp_path, rehash=["cases.parquet"]), replay=0)
    [mismatch] = named(report, "cases.parquet", "differs from the re-expanded scenario")
    assert (mismatch.case, mismatch.column, mismatch.bundled, mismatch.found) == (FAILING, "speed_kmh", 40, 50)


def test_an_edited_scenario_is_caught_by_re_expansion(bundle_path, tmp_path):
    """The speed axis of the bundled scenario starts at 20 km/h instead of 10 (MANIFEST.json re-hashed): the
    10 km/h case is no longer in the expansion."""
    members = read_bundle_members(bundle_path)
    name = "scenario/person_on_track.yaml"
    text = members[name].decode()
    assert "speed_kmh: {from: 10, to: 50, step: 10}" in text
    members[name] = text.replace("speed_kmh: {from: 10,", "speed_kmh: {from: 20,").encode()
    report = verify_bundle(repacked(members, tmp_path, rehash=[name]), replay=0)
    [mismatch] = named(report, "cases.parquet", "expands to no case of this id")
    assert mismatch.case == PASSING


# --- signatures ---------------------------------------------------------------------------------------

def test_keygen_writes_a_private_key_only_its_owner_reads(keys):
    private_path, public_path = keys
    assert stat.S_IMODE(private_path.stat().st_mode) == 0o600
    assert private_path.read_text().startswith("-----BEGIN PRIVATE KEY-----")
    assert public_path.read_text().startswith("-----BEGIN PUBLIC KEY-----")
    with pytest.raises(BundleError, match="exists already; keygen never overwrites a key"):
        keygen(str(private_path)[:-len(".private.pem")])


def test_signed_bundle_verifies_with_its_public_key(signed_path, keys, tmp_path):
    members = read_bundle_members(signed_path)
    assert len(members[SIGNATURE_NAME]) == 64
    report = verify_bundle(signed_path, replay=0, public_key=keys[1])
    assert (report.exit_code, report.signature) == (0, "valid")
    assert verify_bundle(signed_path, replay=0).signature.startswith("not checked")
    other = keygen(tmp_path / "other")
    wrong = verify_bundle(signed_path, replay=0, public_key=other[1])
    assert (wrong.exit_code, wrong.signature) == (1, "invalid")
    assert named(wrong, SIGNATURE_NAME, "does not verify")


def test_a_flipped_byte_in_a_signed_manifest_breaks_the_signature(signed_path, keys, tmp_path):
    members = read_bundle_members(signed_path)
    text = members[MANIFEST_NAME].decode()
    digest = json.loads(text)["members"]["report.html"]
    changed = digest[:-1] + ("0" if digest[-1] != "0" else "1")
    members[MANIFEST_NAME] = text.replace(digest, changed).encode()
    report = verify_bundle(pack_members(members, tmp_path / "t.zip"), replay=0, public_key=keys[1])
    assert (report.exit_code, report.signature) == (1, "invalid")
    assert named(report, SIGNATURE_NAME, "does not verify")
    [hashed] = named(report, "report.html", "content changed")
    assert hashed.bundled == changed


def test_a_stripped_signature_is_a_mismatch_when_a_key_is_given(signed_path, keys, tmp_path):
    members = read_bundle_members(signed_path)
    del members[SIGNATURE_NAME]
    report = verify_bundle(pack_members(members, tmp_path / "t.zip"), replay=0, public_key=keys[1])
    assert (report.exit_code, report.signature) == (1, "unsigned")
    assert named(report, SIGNATURE_NAME, "the bundle is unsigned")


def test_main_keygen_refuses_an_existing_key(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    bundle.add_arguments_keygen(parser)
    args = parser.parse_args(["--out", str(tmp_path / "k")])
    assert bundle.main_keygen(args) == 0
    assert bundle.main_keygen(args) == 2
    assert "exists already" in capsys.readouterr().err


# --- refusals ---------------------------------------------------------------------------------------

def test_an_incomplete_or_changed_run_is_refused_with_every_problem(run_dir, tmp_path, capsys):
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["complete"] = False
    (copy / "manifest.json").write_text(json.dumps(manifest))
    (copy / "cases" / f"{PASSING}.json").unlink()
    (copy / "junit.xml").write_bytes((copy / "junit.xml").read_bytes() + b"\n")
    (copy / "stray.txt").write_text("added after the run")
    with pytest.raises(BundleError) as caught:
        write_bundle(copy, tmp_path / "b.tar.zst", base_dir=ROOT)
    problems = caught.value.problems
    assert any(f"cases/{PASSING}.json: missing; cases.parquet lists case_id={PASSING}" in p for p in problems)
    assert any("complete=False; a bundle needs a manifest with complete: true" in p for p in problems)
    assert any("junit.xml: sha256=" in p and "differs from manifest.json's" in p for p in problems)
    assert any("stray.txt: not listed in manifest.json" in p for p in problems)
    assert len(problems) == 5  # the four above and the manifest listing the removed record
    assert not (tmp_path / "b.tar.zst").exists()
    parser = argparse.ArgumentParser()
    bundle.add_arguments_bundle(parser)
    assert bundle.main_bundle(parser.parse_args([str(copy), "--out", str(tmp_path / "b.zip"),
                                                 "--base-dir", str(ROOT)])) == 2
    assert "cannot be bundled, 5 problem(s)" in capsys.readouterr().err
    assert isinstance(caught.value, RailcertError)


def test_a_run_without_results_or_manifest_is_refused(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(BundleError) as caught:
        write_bundle(tmp_path / "empty", tmp_path / "b.tar.zst", base_dir=ROOT)
    text = str(caught.value)
    assert "manifest.json: missing" in text and "results.parquet: missing" in text and \
           "cases.parquet: missing" in text
    with pytest.raises(BundleError, match="a bundle is NAME.tar.zst or NAME.zip"):
        write_bundle(tmp_path / "empty", tmp_path / "b.tar.gz")


def test_a_scenario_edited_since_the_run_is_refused(run_dir, tmp_path):
    """base_dir holds a copy of the scenario folder with one file changed."""
    base = tmp_path / "base"
    shutil.copytree(ROOT / "scenarios", base / "scenarios")
    shutil.copytree(ROOT / "fixtures" / "velodyne", base / "fixtures" / "velodyne")
    (base / "scenarios/common/branch_line.yaml").write_text(
        (ROOT / "scenarios/common/branch_line.yaml").read_text() + "\n# edited\n")
    with pytest.raises(BundleError, match=r"scenario file .*branch_line.yaml: sha256=\w+ differs from the "
                                          "manifest's sha256="):
        write_bundle(run_dir, tmp_path / "b.tar.zst", base_dir=base)


def test_a_run_in_use_is_refused(run_dir, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    with RunLock(copy, program="railcert run"):
        with pytest.raises(BundleError, match=r"is in use by railcert run, pid \d+ .*bundle it once that run has "
                                              "finished"):
            write_bundle(copy, tmp_path / "b.tar.zst", base_dir=ROOT)
    assert write_bundle(copy, tmp_path / "b.tar.zst", base_dir=ROOT).is_file()


def test_a_key_that_cannot_sign_is_refused(run_dir, keys, tmp_path):
    with pytest.raises(BundleError, match="sign_key=.*signer.public.pem: not an unencrypted PEM private key"):
        write_bundle(run_dir, tmp_path / "b.tar.zst", sign_key=keys[1], base_dir=ROOT)
    assert not (tmp_path / "b.tar.zst").exists()


def test_the_fmu_binary_travels_with_its_source_hash(run_dir, tmp_path):
    """A closed-loop run's identity.fmu (the real built FMU): the binary is bundled under inputs/fmu/, its
    source hash in MANIFEST.json; a replaced binary is named, and a rebuilt one refused at bundling."""
    fmu = fmu_identity(cache_dir=tmp_path / "cache")
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["identity"]["fmu"] = fmu
    manifest["document_id"] = bundle.run_document_id(manifest)
    (copy / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    path = write_bundle(copy, tmp_path / "loop.zip", base_dir=ROOT)
    members = read_bundle_members(path)
    member = f"inputs/fmu/{Path(fmu['binary_path']).name}"
    assert members[member] == Path(fmu["binary_path"]).read_bytes()
    entry = json.loads(members[MANIFEST_NAME])["fmu"]
    assert (entry["member"], entry["binary_sha256"], entry["source_sha256"]) == (
        member, fmu["binary_sha256"], fmu["source_sha256"])
    assert verify_bundle(path, replay=0).exit_code == 0
    members[member] = flipped(members[member])
    report = verify_bundle(repacked(members, tmp_path, rehash=[member]), replay=0)
    [mismatch] = report.mismatches
    assert mismatch.file == member and "identity.fmu.binary_sha256" in mismatch.what
    Path(fmu["binary_path"]).write_bytes(members[member])
    with pytest.raises(BundleError, match="FMU binary .*differs from the manifest's binary_sha256"):
        write_bundle(copy, tmp_path / "again.zip", base_dir=ROOT)


# --- unreadable input ---------------------------------------------------------------------------------

@pytest.mark.parametrize("content", [b"name,value\n1,2\n", b"", None], ids=["foreign", "empty", "truncated"])
def test_not_a_bundle_is_one_line_and_exit_2(bundle_path, tmp_path, content, capsys):
    path = tmp_path / "x.tar.zst"
    path.write_bytes(bundle_path.read_bytes()[:len(bundle_path.read_bytes()) // 2] if content is None else content)
    assert bundle.main_verify(verify_args(path)) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert len(captured.err.strip().splitlines()) == 1 and f"bundle={path}" in captured.err
    with pytest.raises(BundleReadError):
        verify_bundle(path)


def test_a_zip_without_manifest_or_with_an_unsafe_name_is_not_a_bundle(tmp_path):
    with pytest.raises(BundleReadError, match="holds no MANIFEST.json"):
        verify_bundle(pack_members({"results.parquet": b"x"}, tmp_path / "a.zip"))
    with pytest.raises(BundleReadError, match="is not a relative path inside the bundle"):
        verify_bundle(pack_members({MANIFEST_NAME: b"{}", "../escape": b"x"}, tmp_path / "b.tar.zst"))
    with pytest.raises(BundleReadError, match="format=None"):
        verify_bundle(pack_members({MANIFEST_NAME: b"{}"}, tmp_path / "c.tar.zst"))


def test_replay_argument_and_draw():
    assert verify_args("b.zip").replay == 5
    assert verify_args("b.zip", "--replay", "all").replay == "all"
    assert verify_args("b.zip", "--replay", "0").replay == 0
    with pytest.raises(SystemExit):
        verify_args("b.zip", "--replay", "-1")
    ids = [f"{n:012x}" for n in range(40)]
    first = replay_draw(ids, b"manifest one", 5)
    assert first == replay_draw(list(reversed(ids)), b"manifest one", 5)  # reproducible, order-free
    assert len(set(first)) == 5 and set(first) <= set(ids)
    assert first != replay_draw(ids, b"manifest two", 5)
    assert replay_draw(ids, b"m", 0) == [] and replay_draw(ids, b"m", "all") == sorted(ids)


def test_values_equal_uses_tolerances_and_types():
    assert bundle.values_equal(1.0, 1.0 + 1e-10, 0.0, 1e-9)
    assert not bundle.values_equal(1.0, 1.0 + 1e-8, 0.0, 1e-9)
    assert bundle.values_equal(float("nan"), float("nan"))
    assert not bundle.values_equal(True, 1) and not bundle.values_equal(None, 0.0)
    assert bundle.values_equal([1.0, 2.0], [1.0, 2.0]) and not bundle.values_equal([1.0], [1.0, 2.0])


# --- a second location --------------------------------------------------------------------------------

def test_verify_from_a_second_location_replays_two_cases(bundle_path, tmp_path):
    """The bundle copied elsewhere and verified in a fresh process whose working directory is neither the
    checkout nor the run's: nothing outside the bundle is read but railcert's installed code."""
    elsewhere = tmp_path / "assessor"
    elsewhere.mkdir()
    copy = shutil.copy(bundle_path, elsewhere / "received.tar.zst")
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    result = subprocess.run([sys.executable, "-m", "railcert.harness.bundle", "verify", str(copy), "--replay", "2"],
                            cwd=cwd, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"replay: 2 case(s) ({PASSING}, {FAILING}): verdicts agree 2/2, values agree 2/2" in result.stdout \
        or f"replay: 2 case(s) ({FAILING}, {PASSING}): verdicts agree 2/2, values agree 2/2" in result.stdout
    assert result.stdout.rstrip().endswith("verdict: VERIFIED")
    assert "Traceback" not in result.stderr
