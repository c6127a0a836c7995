"""The generated Cogment spec matches its sources, and the staleness check notices edits."""

import shutil

import pytest

from mtasp.spec import build as build_spec


def test_generated_spec_is_fresh():
    assert not build_spec.is_stale(), "run `make spec`"


def test_spec_exposes_the_three_actor_classes():
    from mtasp.spec import cog_settings, pb

    names = [actor_class.name for actor_class in cog_settings.actor_classes]
    assert names == ["teacher", "student", "intern"]
    assert cog_settings.environment.config_type is pb.EnvConfig
    assert cog_settings.trial.config_type is pb.TrialConfig


def test_editing_a_proto_makes_the_spec_stale(tmp_path, monkeypatch):
    protos = tmp_path / "protos"
    shutil.copytree(build_spec.PROTO_DIR, protos)
    shutil.copy(build_spec.SPEC_FILE, tmp_path / "cogment.yaml")
    monkeypatch.setattr(build_spec, "PROTO_DIR", protos)
    monkeypatch.setattr(build_spec, "SPEC_FILE", tmp_path / "cogment.yaml")
    assert not build_spec.is_stale()
    with open(protos / "mtasp.proto", "a") as proto:
        proto.write("\n// an edit\n")
    assert build_spec.is_stale()
    assert build_spec.main(["--check"]) == 1


def test_a_missing_stub_makes_the_spec_stale(tmp_path, monkeypatch):
    generated = tmp_path / "generated"
    shutil.copytree(build_spec.OUTPUT_DIR, generated)
    monkeypatch.setattr(build_spec, "OUTPUT_DIR", generated)
    assert not build_spec.is_stale()
    (generated / "mtasp_pb2.pyi").unlink()
    assert build_spec.is_stale()


def test_the_stub_declares_every_message():
    stub = (build_spec.OUTPUT_DIR / "mtasp_pb2.pyi").read_text()
    from mtasp.spec import pb

    for message in pb.DESCRIPTOR.message_types_by_name:
        assert f"class {message}(_message.Message)" in stub


@pytest.mark.parametrize("token", ["mtasp.NoSuchMessage", "other.Action"])
def test_unknown_spec_types_are_named(token):
    with pytest.raises(SystemExit, match=token):
        build_spec._proto_token(token, ["mtasp.proto"])


def test_without_its_sources_the_spec_is_only_checked_for_presence(tmp_path, monkeypatch, capsys):
    """An installed wheel has the generated files and neither cogment.yaml nor protos/."""
    monkeypatch.setattr(build_spec, "SPEC_FILE", tmp_path / "cogment.yaml")
    monkeypatch.setattr(build_spec, "PROTO_DIR", tmp_path / "protos")
    assert not build_spec.in_checkout()
    assert not build_spec.is_stale()  # the generated files are there; nothing to hash them against
    monkeypatch.setattr(build_spec, "OUTPUT_DIR", tmp_path / "generated")
    assert build_spec.is_stale()  # missing
    assert build_spec.main(["--check"]) == 1
    assert "an installed package ships its generated spec" in capsys.readouterr().err
