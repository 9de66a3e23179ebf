"""The candump replay sniffs the time format from the log's first 200 lines: estimator/service/replay.py
_head_lines cuts the first block there before decoding, and must give the same 200 lines as decoding the
whole block (CR, CR LF, LF line ends, broken UTF-8 anywhere)."""
import random
from itertools import islice

from estimator.service.io.candump import _lines_of
from estimator.service.replay import _head_lines


def _first(head: bytes, n: int | None) -> list[str]:
    part = head if n is None else _head_lines(head, n)
    text = part.decode("utf-8", "replace").replace("\r\n", "\n").replace("\r", "\n")
    return list(islice(_lines_of(text), 200))


def test_the_head_cut_gives_the_same_first_lines_as_the_whole_block():
    rng = random.Random(12)
    pieces = [b"(1.000000) can0 100#00\n", b"\r\n", b"\r", b"\n", b"\xc3", b"\xa9", b"\xff", b"x", b" ", b"# c\n"]
    for _ in range(2000):
        head = b"".join(rng.choice(pieces) for _ in range(rng.randrange(0, 600)))
        assert _first(head, 200) == _first(head, None)
    assert _head_lines(b"a\nb\nc\n", 2) == b"a\nb\n" and _head_lines(b"a\rb", 2) == b"a\rb"
