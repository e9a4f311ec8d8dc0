"""SemanticCode: round trips (property-based), the documented bit order, clear errors."""
import numpy as np
import pytest
from hypothesis import given, strategies as st

from touchgrasp.codes import INTENTIONS, PARTS, CodeError, SemanticCode, touch_bits_matrix

codes = st.integers(min_value=0, max_value=(1 << 20) - 1)


def test_part_order_is_the_seed_order():
    assert len(PARTS) == 16 and len(INTENTIONS) == 4
    assert PARTS[:3] == ("thumb_distal", "thumb_middle", "thumb_proximal")
    assert PARTS[3] == "index_distal" and PARTS[14] == "little_proximal" and PARTS[15] == "palm"
    assert INTENTIONS == ("press", "click", "slide", "firmly_touch")


def test_canonical_example():
    c = SemanticCode.parse("100,000,000,000,000,0|1000")
    assert c.parts == ("thumb_distal",) and c.intentions == ("press",)
    assert str(c) == "100,000,000,000,000,0|1000"
    # documented integer form: the text read as a binary number, MSB first
    assert int(c) == int("10000000000000001000", 2) == 524296
    assert c == SemanticCode.from_parts(["thumb_distal"], ["press"])
    assert c.touches("thumb_distal") and not c.touches("palm")
    assert "thumb_distal" in repr(c)


@given(codes)
def test_int_text_round_trip(n):
    c = SemanticCode.from_int(n)
    assert int(SemanticCode.parse(str(c))) == n
    # independent reference: strip separators and read binary
    assert int(str(c).replace(",", "").replace("|", ""), 2) == n


@given(codes)
def test_names_round_trip(n):
    c = SemanticCode.from_int(n)
    assert SemanticCode.from_parts(c.parts, c.intentions) == c
    bits = c.bits
    ref = np.array([(n >> (19 - k)) & 1 for k in range(20)])
    assert np.array_equal(bits, ref)
    assert np.array_equal(c.touch_bits, ref[:16])
    assert np.array_equal(touch_bits_matrix([c])[0], ref[:16])
    assert hash(c) == hash(SemanticCode.from_int(n))


@pytest.mark.parametrize(
    "text",
    ["", "100,000,000,000,000|1000", "100,000,000,000,000,0|100", "100,000,000,000,000,2|1000",
     "1000,00,000,000,000,0|1000", "100 000 000 000 000 0|1000", "100,000,000,000,000,0-1000"],
)
def test_malformed_text(text):
    with pytest.raises(CodeError, match="expected"):
        SemanticCode.parse(text)


@pytest.mark.parametrize("n", [-1, 1 << 20, 10**9])
def test_out_of_range(n):
    with pytest.raises(CodeError, match="20 bits"):
        SemanticCode.from_int(n)


def test_unknown_names():
    with pytest.raises(CodeError, match="unknown hand part 'pinky'"):
        SemanticCode.from_parts(["pinky"])
    with pytest.raises(CodeError, match="unknown intention"):
        SemanticCode.from_parts([], ["squeeze"])
    assert isinstance(CodeError("x"), ValueError)


def test_cli_explain():
    from click.testing import CliRunner
    from touchgrasp.cli import cli

    r = CliRunner().invoke(cli, ["code", "explain", "100,000,000,000,000,0|1000"])
    assert r.exit_code == 0 and "thumb_distal" in r.output and "press" in r.output
    r = CliRunner().invoke(cli, ["code", "explain", "12,3"])
    assert r.exit_code == 2 and "malformed" in r.output
