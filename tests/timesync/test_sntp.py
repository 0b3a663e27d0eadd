"""The SNTP codec: golden bytes from the reference, round trips, reply checks."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from youbotloc.timesync import sntp
from youbotloc.timesync.errors import (
    BadReplyError,
    KissOfDeathError,
    OriginateMismatchError,
    UnsynchronisedServerError,
)

# Unix-epoch ns that RFC 4330's era rule (top bit set: 1968-2036, else 2036-2104) can resolve
ERA_RULE_NS = st.integers(min_value=-(2 ** 31 - 2_208_988_800) * 10 ** 9 + 10 ** 9,
                          max_value=(2 ** 32 + 2 ** 31 - 2_208_988_800) * 10 ** 9 - 10 ** 9)
ANY_NS = st.integers(min_value=-(10 ** 19), max_value=10 ** 19)


def test_epoch_constants() -> None:
    assert sntp.JAN_1970 == 2_208_988_800
    assert sntp.unix_ns_to_ntp(0) == 0x83AA7E80 << 32
    assert sntp.ntp_to_unix_ns(0x83AA7E80 << 32) == 0
    # half a second is fraction 0x80000000
    assert sntp.unix_ns_to_ntp(500_000_000) == (0x83AA7E80 << 32) | 0x80000000


def test_request_golden_bytes() -> None:
    t1 = 1_700_000_000 * 10 ** 9 + 250_000_000
    req = sntp.build_request(t1)
    assert len(req) == 48
    assert req[0] == 0x23  # LI 0, VN 4, mode 3
    assert req[1:40] == bytes(39)
    secs, frac = struct.unpack("!II", req[40:48])
    assert secs == 1_700_000_000 + 2_208_988_800
    assert frac == 0x40000000  # a quarter second


def test_reply_layout_and_echo() -> None:
    t1 = 1_700_000_000 * 10 ** 9
    req = sntp.build_request(t1)
    rep = sntp.build_reply(req, t1 + 10 ** 6, t1 + 2 * 10 ** 6, stratum=8)
    assert len(rep) == 48
    assert rep[0] == 0x24  # LI 0, VN 4, mode 4
    assert rep[1] == 8
    assert rep[12:16] == b"\x7f\x7f\x01\x01"
    assert rep[24:32] == req[40:48]  # originate echoes our transmit
    r = sntp.parse_reply(rep, request=req)
    assert r.t2_unix_ns == t1 + 10 ** 6
    assert r.t3_unix_ns == t1 + 2 * 10 ** 6
    assert sntp.format_ref_id(r.ref_id, r.stratum) == "127.127.1.1"


def test_version3_request_answered_as_v3() -> None:
    req = sntp.build_request(10 ** 18, version=3)
    assert req[0] == 0x1B
    assert sntp.build_reply(req, 10 ** 18, 10 ** 18)[0] == 0x1C


def test_offset_delay_signs_and_rfc2030_typo() -> None:
    # server 5 ms ahead, 1 ms each way, 0.2 ms hold time
    t1 = 0
    t2 = t1 + 1_000_000 + 5_000_000
    t3 = t2 + 200_000
    t4 = t3 - 5_000_000 + 1_000_000
    off, delay = sntp.offset_delay(t1, t2, t3, t4)
    assert off == 5_000_000  # positive: remote ahead (client behind)
    assert delay == 2_000_000
    assert delay != (t4 - t1) - (t2 - t3)  # the misprinted RFC 2030 form differs


@given(ERA_RULE_NS)
def test_ntp_timestamp_round_trip_era_rule(t: int) -> None:
    assert sntp.ntp_to_unix_ns(sntp.unix_ns_to_ntp(t)) == t


@given(ANY_NS, st.integers(min_value=-(2 ** 60), max_value=2 ** 60))
def test_ntp_timestamp_round_trip_with_pivot(t: int, dpivot: int) -> None:
    pivot = t + dpivot  # any pivot within 68 years (2**60 ns is 36 years)
    assert sntp.ntp_to_unix_ns(sntp.unix_ns_to_ntp(t), pivot) == t


@given(st.integers(min_value=0, max_value=2 ** 64 - 1))
def test_ntp_to_unix_and_back_within_a_fraction_unit(ntp: int) -> None:
    back = sntp.unix_ns_to_ntp(sntp.ntp_to_unix_ns(ntp))
    diff = (back - ntp) % 2 ** 64
    assert min(diff, 2 ** 64 - diff) <= 3  # 1 ns is 4.3 fraction units


@given(st.integers(min_value=0, max_value=65535 * 10 ** 9))
def test_ntp_short_round_trip(ns: int) -> None:
    assert abs(sntp.ntp_short_to_ns(sntp.ns_to_ntp_short(ns)) - ns) <= 8 * 10 ** 3  # 15 us units


packets = st.builds(
    sntp.NtpPacket,
    leap=st.integers(0, 3), version=st.integers(0, 7), mode=st.integers(0, 7),
    stratum=st.integers(0, 255), poll=st.integers(-128, 127), precision=st.integers(-128, 127),
    root_delay=st.integers(0, 2 ** 32 - 1), root_dispersion=st.integers(0, 2 ** 32 - 1),
    ref_id=st.binary(min_size=4, max_size=4), reference_ts=st.integers(0, 2 ** 64 - 1),
    originate_ts=st.integers(0, 2 ** 64 - 1), receive_ts=st.integers(0, 2 ** 64 - 1),
    transmit_ts=st.integers(0, 2 ** 64 - 1))


@given(packets)
def test_packet_codec_round_trip(p: sntp.NtpPacket) -> None:
    data = sntp.encode_packet(p)
    assert len(data) == 48
    assert sntp.decode_packet(data) == p
    assert sntp.decode_packet(data + b"\x00" * 20) == p  # extension fields ignored


@given(st.integers(min_value=10 ** 18, max_value=3 * 10 ** 18),
       st.integers(min_value=-10 ** 12, max_value=10 ** 12),
       st.integers(min_value=0, max_value=10 ** 9), st.integers(min_value=1, max_value=15))
def test_build_parse_reply_round_trip(t1: int, off: int, hold: int, stratum: int) -> None:
    req = sntp.build_request(t1)
    rep = sntp.build_reply(req, t1 + off, t1 + off + hold, stratum=stratum)
    r = sntp.parse_reply(rep, request=req, pivot_unix_ns=t1)
    assert (r.t2_unix_ns, r.t3_unix_ns, r.stratum) == (t1 + off, t1 + off + hold, stratum)


def test_short_reply_rejected() -> None:
    req = sntp.build_request(10 ** 18)
    with pytest.raises(BadReplyError, match="too short"):
        sntp.parse_reply(b"\x24" * 20, request=req)


def test_client_mode_reply_rejected() -> None:
    req = sntp.build_request(10 ** 18)
    with pytest.raises(BadReplyError, match="mode 3"):
        sntp.parse_reply(req, request=req)


def test_originate_mismatch() -> None:
    req = sntp.build_request(10 ** 18)
    other = sntp.build_request(10 ** 18 + 1000)
    rep = sntp.build_reply(other, 10 ** 18, 10 ** 18)
    with pytest.raises(OriginateMismatchError, match="originate"):
        sntp.parse_reply(rep, request=req)


def test_kiss_of_death() -> None:
    req = sntp.build_request(10 ** 18)
    rep = sntp.build_reply(req, 10 ** 18, 10 ** 18, stratum=0, ref_id=b"RATE")
    with pytest.raises(KissOfDeathError) as ei:
        sntp.parse_reply(rep, request=req)
    assert ei.value.code == "RATE"
    assert "RATE" in str(ei.value)


@pytest.mark.parametrize(("stratum", "leap"), [(16, 0), (8, 3)])
def test_unsynchronised(stratum: int, leap: int) -> None:
    req = sntp.build_request(10 ** 18)
    rep = sntp.build_reply(req, 10 ** 18, 10 ** 18, stratum=stratum, leap=leap)
    with pytest.raises(UnsynchronisedServerError, match="not synchronised"):
        sntp.parse_reply(rep, request=req)


def test_zero_timestamps_rejected() -> None:
    req = sntp.build_request(10 ** 18)
    p = sntp.decode_packet(sntp.build_reply(req, 10 ** 18, 10 ** 18))
    import dataclasses
    bad = sntp.encode_packet(dataclasses.replace(p, transmit_ts=0))
    with pytest.raises(BadReplyError, match="zero"):
        sntp.parse_reply(bad, request=req)


def test_server_refuses_non_client_request() -> None:
    req = sntp.build_request(10 ** 18)
    rep = sntp.build_reply(req, 10 ** 18, 10 ** 18)
    with pytest.raises(BadReplyError):
        sntp.build_reply(rep, 10 ** 18, 10 ** 18)


def test_format_ref_id() -> None:
    assert sntp.format_ref_id(b"GPS\x00", 1) == "GPS"
    assert sntp.format_ref_id(b"\xc0\xa8\x00\x01", 2) == "192.168.0.1"
