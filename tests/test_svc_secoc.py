"""Issue 12.7, authenticated outputs (option): SecOC on our frames; `estimator verify` accepts what we sent
and rejects an altered, replayed, re-ordered, unauthenticated or foreign-key frame."""
from __future__ import annotations

import threading
import time

import can
import pytest

pytest.importorskip("cryptography")

from estimator.cli import main as est_main  # noqa: E402
from estimator.config import build_config  # noqa: E402
from estimator.service import secoc  # noqa: E402
from vehicle_sim.cli import main as sim_main  # noqa: E402

KEY = bytes(range(16))
TX = {"ClutchTorqueEst": 0x300, "OutputTorqueEst": 0x301, "EstimatorStatus": 0x310,
      "TorqueEstBounds": 0x302, "ClutchDiagnostics": 0x312,      # (issue 13: the optional messages, signed too)
      "EstimatorPlausibility": 0x314, "ParameterEst": 0x313}


def run(capsys, *argv):
    code = est_main(list(map(str, argv)))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def signed(tmp_path_factory):
    d = tmp_path_factory.mktemp("secoc")
    log = d / "up.log"
    assert sim_main(["--scenario", "upshift-1-2", "--duration", "1.5", "--log", str(log)]) == 0
    (d / "key.hex").write_text(KEY.hex() + "\n")
    assert est_main(["replay", str(log), "--out", str(d / "plain.log"), "--log-level", "error"]) == 0
    assert est_main(["replay", str(log), "--out", str(d / "signed.log"), "--secoc-key", str(d / "key.hex"),
                     "--log-level", "error"]) == 0
    return d


def _lines(p):
    return p.read_text().splitlines()


def _aid(line):
    return int(line.split()[2].split("#")[0], 16)


def test_every_frame_of_ours_is_followed_by_its_auth_frame_and_the_estimates_are_unchanged(signed):
    plain, lines = _lines(signed / "plain.log"), _lines(signed / "signed.log")
    assert [ln for ln in lines if _aid(ln) != 0x311] == plain
    assert len(lines) == 2 * len(plain) > 300
    for ours, auth in zip(lines[::2], lines[1::2]):
        assert _aid(auth) == 0x311 and ours.split()[0] == auth.split()[0]


def test_verify_accepts_what_we_sent(signed, capsys):
    code, out, _ = run(capsys, "verify", signed / "signed.log", "--secoc-key", signed / "key.hex")
    n = len(_lines(signed / "plain.log"))
    assert code == 0 and f"{n} frames verified, 0 failed" in out and "0 without authentication" in out, out


def _tampered(signed, name, edit):
    lines = _lines(signed / "signed.log")
    edit(lines)
    p = signed / f"{name}.log"
    p.write_text("\n".join(lines) + "\n")
    return p


def _flip_data(line):
    head, data = line.rsplit("#", 1)
    return f"{head}#{data[:-1]}{'0' if data[-1] != '0' else '1'}"


@pytest.mark.parametrize("fault, failed", [
    ("altered", "1 failed the MAC"),          # one data bit of one estimate frame
    ("replayed", "1 failed the MAC"),         # an old pair sent again at the end
    ("reordered", "1 failed the MAC"),        # two pairs swapped: the later FV first, then the earlier
    ("stripped", "1 without authentication"),  # an auth frame removed
])
def test_verify_rejects_an_altered_replayed_reordered_or_unauthenticated_frame(signed, capsys, fault, failed):
    def edit(lines):
        if fault == "altered":
            lines[40] = _flip_data(lines[40])
        elif fault == "replayed":
            lines += lines[40:42]
        elif fault == "reordered":
            lines[40:42], lines[42:44] = lines[42:44], lines[40:42]
        else:
            del lines[41]
    code, out, _ = run(capsys, "verify", _tampered(signed, fault, edit), "--secoc-key", signed / "key.hex")
    assert code == secoc.EXIT_VERIFY_FAILED and failed in out, out


def test_another_key_fails_every_frame_and_an_unsigned_log_fails(signed, capsys):
    other = signed / "other.key"
    other.write_bytes(bytes(16))
    code, out, _ = run(capsys, "verify", signed / "signed.log", "--secoc-key", other)
    assert code == secoc.EXIT_VERIFY_FAILED and "0 frames verified" in out, out
    code, out, _ = run(capsys, "verify", signed / "plain.log", "--secoc-key", signed / "key.hex")
    assert code == secoc.EXIT_VERIFY_FAILED and "0 frames verified" in out, out


def test_bad_keys_and_a_key_in_the_config_are_one_line_errors(signed, tmp_path, capsys):
    bad = tmp_path / "bad.key"
    bad.write_text("00ff\n")
    code, _, err = run(capsys, "verify", signed / "signed.log", "--secoc-key", bad)
    assert code == 2 and "not a 128-bit key" in err and len(err.strip().splitlines()) == 1, err
    cfg = tmp_path / "c.toml"
    cfg.write_text('[secoc]\nenabled = true\nkey = "000102030405060708090a0b0c0d0e0f"\n')
    code, _, err = run(capsys, "verify", signed / "signed.log", "--secoc-key", signed / "key.hex",
                       "--config", cfg)
    assert code == 2 and "never read from a config file" in err, err


def test_a_broken_dbc_in_the_config_is_a_one_line_error_of_verify(signed, tmp_path, capsys):
    """`verify` derives the signed IDs from the config's DBCs (as the pipeline): a broken one is named in one
    line, exit 2, not an internal error."""
    bad = tmp_path / "bad.dbc"
    bad.write_text("BO_ garbage\n")
    for key in ("output_dbc", "dbc"):
        cfg = tmp_path / f"{key}.toml"
        cfg.write_text(f'[files]\n{key} = "{bad}"\n')
        code, _, err = run(capsys, "verify", signed / "signed.log", "--secoc-key", signed / "key.hex", "--config", cfg)
        assert code == 2 and str(bad) in err and len(err.strip().splitlines()) == 1, (key, err)


def test_freshness_continues_above_the_reservation_after_a_restart(tmp_path):
    f = tmp_path / "fv"
    s1 = secoc.Signer(KEY, TX, 0x311, store=secoc.FreshnessStore(f))
    for _ in range(secoc.BLOCK + 10):          # crosses one reservation
        s1.payload(0x300, bytes(8))
    used = s1.fv
    s2 = secoc.Signer(KEY, TX, 0x311, store=secoc.FreshnessStore(f))       # the daemon restarted
    assert s2.fv >= used and s2.fv - used <= secoc.BLOCK
    v = secoc.Verifier(KEY, TX, 0x311, fv_start=used - 5)
    v.feed(0x300, bytes(8))
    v.feed(0x311, s2.payload(0x300, bytes(8)))
    assert v.finish().verified == 1


def test_the_daemon_signs_with_the_systemd_credential(tmp_path, monkeypatch):
    from estimator.calibration import load_calibration
    from estimator.service.daemon import Daemon
    from dbc.codec import Codec

    (tmp_path / "secoc-key").write_bytes(KEY)
    cfg = build_config({"bus": {"interface": "virtual", "channel": "secoc-test"},
                        "secoc": {"enabled": True, "freshness_file": str(tmp_path / "fv")}})
    monkeypatch.delenv("CREDENTIALS_DIRECTORY", raising=False)
    with pytest.raises(secoc.ConfigError, match="CREDENTIALS_DIRECTORY"):
        Daemon(cfg, load_calibration(None), Codec(), install_signals=False)
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(tmp_path))
    d = Daemon(cfg, load_calibration(None), Codec(), install_signals=False)
    listener = can.Bus(interface="virtual", channel="secoc-test")
    th = threading.Thread(target=d.run, daemon=True)
    th.start()
    assert d.ready.wait(10)
    got = []
    try:
        sender = can.Bus(interface="virtual", channel="secoc-test")
        log = tmp_path / "in.log"
        assert sim_main(["--scenario", "upshift-1-2", "--duration", "1.0", "--log", str(log), "--no-truth"]) == 0
        from estimator.service.io import open_log

        frames = list(open_log(str(log)))
        t0, first = time.monotonic(), frames[0].timestamp
        for m in frames:
            while time.monotonic() - t0 < m.timestamp - first:   # real time: the daemon's own clock
                time.sleep(0.0005)
            sender.send(m)
        time.sleep(0.3)
    finally:
        d.request_stop()
        th.join(5)
        while (m := listener.recv(0.2)) is not None:      # everything the stopped daemon sent
            got.append(m)
        listener.shutdown()
        sender.shutdown()
    v = secoc.Verifier(KEY, TX, 0x311)
    # the listener also sees the sender's input frames: only ours and the auth frames matter
    for m in got:
        v.feed(m.arbitration_id, bytes(m.data))
    r = v.finish()
    assert r.verified > 20 and r.failed == 0, r
    assert int((tmp_path / "fv").read_text()) > r.verified
