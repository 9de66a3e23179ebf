"""Authenticated outputs (option): AUTOSAR SecOC on the estimate and status frames.

Our estimate frames are full 8-byte classic CAN frames, so the authentication information travels in a
separate cryptographic PDU right after each authentic frame — AUTOSAR SecOC's "secured I-PDU collection"
with a message link — the `EstimatorAuth` message of dbc/clutch_torque.dbc (default ID 0x311):

    AuthLink       0|8   which frame it authenticates: 0 ClutchTorqueEst, 1 OutputTorqueEst, 2 EstimatorStatus
    AuthFreshness  8|24  the 24 least significant bits of the freshness value (FV)
    AuthMac        32|32 the 32 most significant bits of AES-128-CMAC over the authentication data

The authentication data are laid out as cantools.autosar.secoc.compute_authenticator lays them out:
data ID (u16 big-endian: the authentic frame's CAN ID) || authentic payload (its bytes) || the full FV
(u64 big-endian). The CMAC comes from `cryptography` (extra `secoc`).

Freshness: one 64-bit counter per sender, +1 per authenticated frame, so every data ID sees strictly
increasing values. A receiver rebuilds the full FV from its last accepted one (`Verifier`): the
smallest value above it with the received 24 bits; a frame replayed, re-ordered or altered then fails the
MAC. The daemon keeps its counter across restarts in `secoc.freshness_file` by reserving blocks ahead
(written before use; a restart continues above the last reservation). A replay starts at 1 (or
--secoc-fv-start) so that its output is reproducible.

The key is never read from a config file or a log: the daemon takes it from a systemd credential
(`LoadCredential=secoc-key:/etc/clutch-torque-estimator/secoc.key`, read from $CREDENTIALS_DIRECTORY),
`replay` and `verify` from --secoc-key FILE. A key file holds 16 bytes, raw or as 32 hex digits.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from estimator.errors import ConfigError, LogError

AUTH_MSG = "EstimatorAuth"
FV_TX_BITS = 24
MAC_BITS = 32
BLOCK = 4096               # freshness values reserved per write of the freshness file
EXIT_VERIFY_FAILED = 5     # `estimator verify`: a frame failed (docs/service.md, exit codes)


def _cmac_class():
    try:
        from cryptography.hazmat.primitives import cmac
        from cryptography.hazmat.primitives.ciphers import algorithms
    except ModuleNotFoundError:
        raise ConfigError("authenticated outputs need the `secoc` extra (pip install "
                          "'clutch-torque-estimator[secoc]': the cryptography package)") from None
    return cmac.CMAC, algorithms.AES


def read_key(path: str | Path) -> bytes:
    """A 128-bit key from a file: 16 raw bytes or 32 hex digits (whitespace around ignored)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise ConfigError(f"secoc key {p}: {e.strerror or e}") from None
    text = raw.strip()
    if len(raw) == 16:
        return raw
    try:
        key = bytes.fromhex(text.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        key = b""
    if len(key) != 16:
        raise ConfigError(f"secoc key {p}: not a 128-bit key (16 bytes, or 32 hex digits)")
    return key


def credential_key(name: str) -> bytes:
    """The key of the systemd credential `name` ($CREDENTIALS_DIRECTORY/name, LoadCredential=)."""
    d = os.environ.get("CREDENTIALS_DIRECTORY")
    if not d:
        raise ConfigError(f"secoc.enabled: no systemd credential {name!r} ($CREDENTIALS_DIRECTORY unset: "
                          f"LoadCredential={name}:FILE in the unit, docs/deploy.md)")
    return read_key(Path(d) / name)


class Mac:
    """Truncated AES-128-CMAC of SecOC's authentication data."""

    def __init__(self, key: bytes):
        self._cmac, self._aes = _cmac_class()
        self._key = self._aes(key)

    def __call__(self, data_id: int, payload: bytes, fv: int) -> int:
        c = self._cmac(self._key)
        c.update(data_id.to_bytes(2, "big") + bytes(payload) + fv.to_bytes(8, "big"))
        return int.from_bytes(c.finalize()[:MAC_BITS // 8], "big")


#: AuthLink value of each of our messages (the optional ones of issue 13 when the pipeline sends them)
LINK_NAMES = ("ClutchTorqueEst", "OutputTorqueEst", "EstimatorStatus", "TorqueEstBounds", "ClutchDiagnostics",
              "EstimatorPlausibility", "ParameterEst", "ClutchFrictionEst")


def auth_payload(link: int, fv: int, mac: int) -> bytes:
    """EstimatorAuth's 8 bytes (little-endian signals, as the DBC lays them out)."""
    return (link | (fv & ((1 << FV_TX_BITS) - 1)) << 8 | mac << 32).to_bytes(8, "little")


def parse_auth(data: bytes) -> tuple[int, int, int]:
    v = int.from_bytes(bytes(data[:8]).ljust(8, b"\0"), "little")
    return v & 0xFF, (v >> 8) & ((1 << FV_TX_BITS) - 1), v >> 32


class FreshnessStore:
    """The daemon's freshness counter across restarts: the file holds the first value not yet handed out
    by any run; values are reserved BLOCK at a time, the file written (atomically) before they are used."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            text = self.path.read_text().strip() if self.path.exists() else "1"
            self.next = max(1, int(text))
        except (OSError, ValueError) as e:
            raise ConfigError(f"secoc.freshness_file {self.path}: unreadable ({e})") from None
        self.limit = self.next
        self.reserve(self.next)

    def reserve(self, fv: int) -> None:
        """Make sure `fv` is covered by a written reservation."""
        if fv < self.limit:
            return
        limit = fv + BLOCK
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            tmp.write_text(f"{limit}\n")
            os.replace(tmp, self.path)
        except OSError as e:
            raise ConfigError(f"secoc.freshness_file {self.path}: cannot write ({e.strerror or e})") from None
        self.limit = limit


class Signer:
    """Appends an EstimatorAuth frame after each authentic frame (our estimate and status frames)."""

    def __init__(self, key: bytes, tx_ids: dict[str, int], auth_id: int, fv_start: int = 1,
                 store: FreshnessStore | None = None):
        self.mac = Mac(key)
        self.links = {tx_ids[n]: i for i, n in enumerate(LINK_NAMES) if n in tx_ids}
        self.auth_id = auth_id
        self.store = store
        self.fv = max(fv_start, store.next) if store is not None else fv_start
        self.signed = 0

    def payload(self, aid: int, data: bytes) -> bytes | None:
        """EstimatorAuth data for one of our frames, None for any other frame."""
        link = self.links.get(aid)
        if link is None:
            return None
        if self.store is not None:
            self.store.reserve(self.fv)
        out = auth_payload(link, self.fv, self.mac(aid, data, self.fv))
        self.fv += 1
        self.signed += 1
        return out

    def tuples(self, frames: list) -> list:
        """Replay's output frames (t_us, aid, extended, data), each of ours followed by its auth frame."""
        out = []
        for f in frames:
            out.append(f)
            a = self.payload(f[1], f[3])
            if a is not None:
                out.append((f[0], self.auth_id, False, a))
        return out

    def messages(self, frames: list) -> list:
        """The daemon's can.Message frames, each of ours followed by its auth frame."""
        import can

        out = []
        for m in frames:
            out.append(m)
            a = self.payload(m.arbitration_id, bytes(m.data))
            if a is not None:
                out.append(can.Message(timestamp=m.timestamp, arbitration_id=self.auth_id, is_extended_id=False,
                                       data=a, channel=m.channel))
        return out


def signer_for(config, tx_ids: dict[str, int], previous: Signer | None = None) -> Signer | None:
    """The daemon's signer when config.secoc.enabled (key from the systemd credential); on a reload the
    freshness continues from `previous`. Raises ConfigError (one line) when the key or store is missing."""
    sc = config.secoc
    if not sc.enabled:
        return None
    key = credential_key(sc.key_credential)
    store = None
    if sc.freshness_file:
        same = previous is not None and previous.store is not None and str(previous.store.path) == sc.freshness_file
        store = previous.store if same else FreshnessStore(sc.freshness_file)
    return Signer(key, tx_ids, sc.auth_id, fv_start=previous.fv if previous is not None else 1, store=store)


@dataclass
class VerifyResult:
    verified: int = 0
    bad_mac: int = 0            # altered, replayed, re-ordered or signed with another key
    unauthenticated: int = 0    # one of our frames without its auth frame
    orphan: int = 0             # an auth frame without the frame it names
    by_message: dict = field(default_factory=dict)

    @property
    def failed(self) -> int:
        return self.bad_mac + self.unauthenticated + self.orphan

    def line(self) -> str:
        return (f"{self.verified} frames verified, {self.bad_mac} failed the MAC (altered, replayed, re-ordered "
                f"or another key), {self.unauthenticated} without authentication, {self.orphan} auth frames "
                f"without their frame")


class Verifier:
    """The consumer's side: pairs each auth frame with the frame it names (the last one of that ID since the
    previous auth frame), rebuilds the full FV from the last accepted value, checks the MAC. Pure."""

    def __init__(self, key: bytes, tx_ids: dict[str, int], auth_id: int, fv_start: int = 1):
        self.mac = Mac(key)
        self.names = tuple(n for n in LINK_NAMES if n in tx_ids)
        self.link_id = {i: tx_ids[n] for i, n in enumerate(LINK_NAMES) if n in tx_ids}   # AuthLink -> ID
        self.ids = frozenset(self.link_id.values())
        self.auth_id = auth_id
        self.last = fv_start - 1            # the last accepted FV
        self.pending: dict[int, bytes] = {}
        self.res = VerifyResult(by_message={n: 0 for n in self.names})

    def full_fv(self, low: int) -> int:
        mod = 1 << FV_TX_BITS
        fv = (self.last & ~(mod - 1)) | low
        if fv <= self.last:
            fv += mod
        return fv

    def feed(self, aid: int, data: bytes) -> None:
        if aid in self.ids:
            if aid in self.pending:         # its auth frame never came
                self.res.unauthenticated += 1
            self.pending[aid] = bytes(data)
            return
        if aid != self.auth_id:
            return
        link, low, mac = parse_auth(data)
        if link not in self.link_id or self.link_id[link] not in self.pending:
            self.res.orphan += 1
            return
        aid_a = self.link_id[link]
        payload = self.pending.pop(aid_a)
        fv = self.full_fv(low)
        if self.mac(aid_a, payload, fv) == mac:
            self.last = fv
            self.res.verified += 1
            self.res.by_message[LINK_NAMES[link]] += 1
        else:
            self.res.bad_mac += 1

    def finish(self) -> VerifyResult:
        self.res.unauthenticated += len(self.pending)
        self.pending.clear()
        return self.res


def verify_log(path: str, key: bytes, tx_ids: dict[str, int], auth_id: int, fv_start: int = 1,
               channel: str | None = None) -> VerifyResult:
    """Verify every one of our frames in a log (any format python-can or our reader opens)."""
    from estimator.service.io import LogError as IoLogError, open_log

    v = Verifier(key, tx_ids, auth_id, fv_start)
    try:
        for m in open_log(path, channel):
            v.feed(m.arbitration_id, bytes(m.data))
    except IoLogError as e:
        raise LogError(str(e)) from None
    except OSError as e:
        raise LogError(f"cannot read log {path}: {e.strerror or e}") from None
    return v.finish()
