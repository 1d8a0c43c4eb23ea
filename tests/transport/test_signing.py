"""Operator signatures on missions and commands (transport/signing.py): the cryptography library's Ed25519."""

import dataclasses
import os
import stat

import numpy as np
import pytest

from transport.signing import (
    Signer,
    SigningKeyError,
    Verifier,
    load_public_key,
    load_replay_state,
    save_replay_state,
    write_operator_key,
)
from transport.wire import Command, Mission, decode, encode


@pytest.fixture()
def ops(tmp_path):
    priv, pub = write_operator_key(tmp_path, "alice")
    other_priv, _ = write_operator_key(tmp_path / "other", "alice")  # same name, another key
    return Signer.from_file(priv), Signer.from_file(other_priv), {"alice": load_public_key(pub)}


def _mission(seq=1, t=100.0):
    return Mission("m1", seq, t, "circle", np.array([[1.0, 2.0], [3.0, 4.0]]), 2.0, 60.0, {"a": 1})


def test_key_files_are_private_and_never_overwritten_unasked(tmp_path):
    priv, pub = write_operator_key(tmp_path, "ops-1")
    assert stat.S_IMODE(os.stat(priv).st_mode) == 0o600
    with pytest.raises(SigningKeyError, match="exists; pass --force"):
        write_operator_key(tmp_path, "ops-1")
    write_operator_key(tmp_path, "ops-1", force=True)
    for bad in ("", "a/b", "x" * 40):
        with pytest.raises(SigningKeyError, match="operator name"):
            write_operator_key(tmp_path, bad)
    with pytest.raises(SigningKeyError, match="no such key file"):
        load_public_key(tmp_path / "nobody.pub")
    (tmp_path / "junk.pub").write_text("not a key")
    with pytest.raises(SigningKeyError, match="not a PEM public key"):
        load_public_key(tmp_path / "junk.pub")


def test_a_signed_record_survives_the_wire_and_verifies(ops):
    alice, _, keys = ops
    v = Verifier(keys)
    for rec in (alice.sign(_mission()), alice.sign(Command(-1, 2, 100.0, "land", "x"))):
        back = decode(encode(rec))
        assert back.sender == "alice" and len(back.sig) == 64
        assert v.check(back, 101.0) is None


def test_forged_unknown_unsigned_tampered_replayed_and_stale_records_are_refused(ops):
    alice, mallory, keys = ops
    v = Verifier(keys, window_s=30.0)
    land = Command(-1, 5, 100.0, "land", "x")
    assert v.check(mallory.sign(land), 100.0).startswith("bad_signature")  # alice's name, another key
    assert v.check(dataclasses.replace(alice.sign(land), sender="bob"), 100.0).startswith("unknown_operator")
    assert v.check(dataclasses.replace(land, sender="alice"), 100.0).startswith("unsigned")
    good = alice.sign(land)
    assert v.check(dataclasses.replace(good, command="estop"), 100.0).startswith("bad_signature")
    assert v.check(dataclasses.replace(good, target_id=3), 100.0).startswith("bad_signature")
    assert v.check(good, 100.0) is None
    assert v.check(good, 105.0).startswith("replay")  # captured and replayed 5 s later
    # risk-reducing commands are taken outside the time window (a drone whose clock is off must still land)...
    assert v.check(alice.sign(Command(-1, 6, 0.0, "hold", "x")), 100.0) is None
    # ...but a mission or any other record only within it (a mission for its own time limit too)
    assert v.check(alice.sign(_mission(seq=7, t=0.0)), 100.0).startswith("stale")
    assert v.check(alice.sign(_mission(seq=8, t=100.0)), 100.0 + 60.0 + 29.0) is None
    assert v.check(alice.sign(_mission(seq=9, t=200.0)), 100.0).startswith("stale")  # from the future
    assert v.rejected == {"bad_signature": 3, "unknown_operator": 1, "unsigned": 1, "replay": 1, "stale": 2}


def test_the_replay_state_survives_a_restart(ops, tmp_path):
    alice, _, keys = ops
    v = Verifier(keys)
    rec = alice.sign(Command(1, 41, 100.0, "land", "x"))
    assert v.check(rec, 100.0) is None
    save_replay_state(tmp_path / "state" / "r.json", v.last_seq)
    again = Verifier(keys, last_seq=load_replay_state(tmp_path / "state" / "r.json"))
    assert again.check(rec, 100.0).startswith("replay")
    assert load_replay_state(tmp_path / "none.json") == {}
    (tmp_path / "bad.json").write_text("{not json")
    assert load_replay_state(tmp_path / "bad.json") == {}
