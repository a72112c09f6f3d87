"""The input side: MAVLink vehicle messages and .tlog records → estimator samples; bad input is skipped and counted."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from navfuse.mavlink.config import InputConfig
from navfuse.mavlink.inputs import AttitudeSample, BaroSample, VehicleDecoder, pressure_altitude_m, read_tlog
from navfuse.records import ImuSample

from .vehicle import pack, stationary_messages, tlog_bytes


def highres(t_s: float, acc=(0.1, -0.2, -9.8), gyro=(0.01, 0.02, -0.03)):
    return mavlink.MAVLink_highres_imu_message(int(t_s * 1e6), *acc, *gyro, 0, 0, 0, 1013.0, 0, 0, 25.0, 0x3F, 0)


def decode_one(msg, **config):
    decoder = VehicleDecoder(InputConfig(**config))
    samples = decoder.feed_bytes(pack(msg))
    return samples, decoder


def test_highres_imu_is_specific_force_and_rate_in_si():
    (sample,), _ = decode_one(highres(10.0))
    assert isinstance(sample, ImuSample) and sample.t == 0.0
    assert sample.f_b == pytest.approx([0.1, -0.2, -9.8]) and sample.omega_b == pytest.approx([0.01, 0.02, -0.03])


def test_scaled_imu_milli_g_and_milliradians_per_second_are_scaled():
    msg = mavlink.MAVLink_scaled_imu_message(1500, 10, -20, -1000, 100, -50, 3, 0, 0, 0, 0)
    (sample,), _ = decode_one(msg)
    assert sample.f_b == pytest.approx([0.0980665, -0.196133, -9.80665])
    assert sample.omega_b == pytest.approx([0.1, -0.05, 0.003])


def test_raw_imu_uses_the_configured_scale():
    msg = mavlink.MAVLink_raw_imu_message(2_000_000, 0, 0, -4096, 0, 0, 164, 0, 0, 0, 0, 0)
    (sample,), _ = decode_one(msg, raw_accel_mps2_per_lsb=9.80665 / 4096, raw_gyro_radps_per_lsb=math.radians(1 / 16.4))
    assert sample.f_b == pytest.approx([0.0, 0.0, -9.80665]) and sample.omega_b[2] == pytest.approx(math.radians(10.0))


def test_scaled_pressure_is_isa_altitude_from_qnh():
    assert pressure_altitude_m(1013.25, 1013.25) == 0.0
    assert pressure_altitude_m(898.76, 1013.25) == pytest.approx(1000.0, abs=1.0)  # ISA table
    (sample,), _ = decode_one(mavlink.MAVLink_scaled_pressure_message(1000, 898.76, 0.0, 1500, 0))
    assert isinstance(sample, BaroSample) and sample.alt_m == pytest.approx(1000.0, abs=1.0) and sample.sigma_m == 0.5


def test_attitude_angles_and_rates():
    (sample,), _ = decode_one(mavlink.MAVLink_attitude_message(500, 0.1, -0.2, 3.0, 0.01, 0.02, 0.03))
    assert isinstance(sample, AttitudeSample)
    assert (sample.roll, sample.pitch, sample.yaw) == pytest.approx((0.1, -0.2, 3.0))


def test_garbage_bytes_between_packets_are_skipped_and_counted():
    decoder = VehicleDecoder(InputConfig())
    stream = pack(highres(1.0)) + bytes([0x00, 0x11, 0x22, 0x33, 0x44]) + pack(highres(1.01)) + b"\x55" * 7 + pack(highres(1.02))
    samples = decoder.feed_bytes(stream)
    assert len(samples) == 3 and decoder.counters["garbage_bytes"] == 12


def test_truncated_packet_in_a_byte_stream_costs_only_itself():
    decoder = VehicleDecoder(InputConfig())
    cut = pack(highres(1.0))[:20]
    samples = decoder.feed_bytes(cut + pack(highres(1.01)) + pack(highres(1.02)))
    assert [round(s.t, 3) for s in samples] == [0.0, 0.01]  # both packets after the cut one survive
    assert decoder.counters["bad_packet"] >= 1


def test_truncated_datagram_is_counted_and_the_next_datagram_decodes():
    decoder = VehicleDecoder(InputConfig())
    assert decoder.feed_bytes(pack(highres(1.0))[:30], datagram=True) == []
    assert len(decoder.feed_bytes(pack(highres(1.01)), datagram=True)) == 1
    assert decoder.counters["truncated_packet"] == 1


def test_corrupted_crc_is_counted_and_skipped():
    decoder = VehicleDecoder(InputConfig())
    bad = bytearray(pack(highres(1.0)))
    bad[15] ^= 0xFF
    assert len(decoder.feed_bytes(bytes(bad) + pack(highres(1.01)))) == 1
    assert decoder.counters["bad_packet"] >= 1


def test_messages_from_an_unexpected_system_are_skipped_and_counted():
    decoder = VehicleDecoder(InputConfig(vehicle_system_id=1))
    samples = decoder.feed_bytes(pack(highres(1.0), system_id=1) + pack(highres(1.01), system_id=77) + pack(highres(1.02), system_id=1))
    assert len(samples) == 2 and decoder.counters["unexpected_system"] == 1


def test_non_finite_imu_and_time_going_backwards_are_counted():
    decoder = VehicleDecoder(InputConfig())
    data = pack(highres(1.0)) + pack(highres(1.01, acc=(np.nan, 0, -9.8))) + pack(highres(0.99)) + pack(highres(1.02))
    assert len(decoder.feed_bytes(data)) == 2
    assert decoder.counters["HIGHRES_IMU_nonfinite"] == 1 and decoder.counters["HIGHRES_IMU_time_backwards"] == 1


def test_auto_imu_source_locks_to_the_first_imu_message():
    decoder = VehicleDecoder(InputConfig())
    scaled = mavlink.MAVLink_scaled_imu_message(1010, 0, 0, -1000, 0, 0, 0, 0, 0, 0, 0)
    decoder.feed_bytes(pack(highres(1.0)) + pack(scaled))
    assert decoder.imu_source == "HIGHRES_IMU" and decoder.counters["imu_other_source"] == 1


def test_tlog_with_a_corrupt_record_skips_it_and_reads_the_rest(tmp_path):
    records = tlog_bytes(stationary_messages(1.0, 60.17, 25.0))
    n = len(records)
    corrupt = bytearray(records[40])
    corrupt[20:30] = b"\xff" * 10
    records[40] = bytes(corrupt)
    path = tmp_path / "flight.tlog"
    path.write_bytes(b"".join(records) + records[0][:15])  # and a record cut off at the end
    counters = __import__("collections").Counter()
    messages = list(read_tlog(path, counters))
    assert len(messages) == n - 1
    assert counters["tlog_corrupt_record"] == 2  # the damaged one and the cut-off tail


def test_tlog_of_pure_garbage_yields_nothing_and_does_not_raise(tmp_path):
    path = tmp_path / "junk.tlog"
    path.write_bytes(np.random.default_rng(7).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    counters = __import__("collections").Counter()
    assert list(read_tlog(path, counters)) == [] and counters["tlog_corrupt_record"] >= 1


def test_tlog_record_timestamp_is_big_endian_microseconds(tmp_path):
    (record,) = tlog_bytes([(1.0, highres(1.0))], unix_start_s=1.7e9)
    assert struct.unpack(">Q", record[:8])[0] == int(1.7e15 + 1e6)


def test_signed_input_accepts_the_right_key_and_counts_unsigned_and_wrong_key_packets():
    from navfuse.mavlink.signing import enable_signing

    key, wrong = bytes(range(32)), bytes(32)

    def signed(msg, with_key: bytes, t_link: int = 0):
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        enable_signing(mav, with_key, link_id=t_link)
        return msg.pack(mav)

    decoder = VehicleDecoder(InputConfig(), signing_key=key)
    data = signed(highres(1.0), key) + pack(highres(1.01)) + signed(highres(1.02), wrong, 1) + signed(highres(1.03), key, 2)
    samples = decoder.feed_bytes(data)
    assert len(samples) == 2 and decoder.counters["bad_signature"] == 2
