#!/usr/bin/env python3
"""Independent Modbus TCP peer: a pymodbus client exercising our virtual turntable server
(register map of devices/virtual-modbus-tcp.toml). Used by tests/modbus_interop.rs.

Usage: modbus_client.py HOST PORT. Prints one `KEY value` line per observation and exits 0 when
every step behaved as the map says, 1 otherwise. Every wait is bounded.
"""
import sys, time, logging

logging.disable(logging.WARNING)
from pymodbus.client import ModbusTcpClient


def s32(hi, lo):
    v = (hi << 16) | lo
    return v - (1 << 32) if v & 0x80000000 else v


def main():
    host, port = sys.argv[1], int(sys.argv[2])
    c = ModbusTcpClient(host, port=port, timeout=2)
    if not c.connect():
        print("ERROR connect")
        return 1
    ok = True
    r = c.read_input_registers(10, count=16, device_id=1)
    ident = b"".join(bytes([w >> 8, w & 0xFF]) for w in r.registers).rstrip(b"\0").decode()
    print("IDENTITY", ident)
    # Command 5 deg/s CCW: rate_setpoint is i32, scale 1e-4, big word order.
    raw = (-50000) & 0xFFFFFFFF
    c.write_registers(2, [raw >> 16, raw & 0xFFFF], device_id=1)
    c.write_register(0, 1, device_id=1)
    rate = 0.0
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        r = c.read_input_registers(0, count=6, device_id=1)
        rate = s32(r.registers[0], r.registers[1]) * 1e-4
        if abs(rate + 5.0) < 1e-3:
            break
        time.sleep(0.05)
    print("RATE", rate)
    ok &= abs(rate + 5.0) < 1e-3
    r = c.read_input_registers(2, count=2, device_id=1)
    angle = ((r.registers[0] << 16) | r.registers[1]) * 1e-7
    print("ANGLE", angle)
    ok &= 0.0 <= angle < 360.0
    # 126 registers is beyond the Modbus limit: the server must answer an exception (or pymodbus
    # refuses to send it; both are acceptable, a 126-register answer is not).
    try:
        r = c.read_input_registers(0, count=126, device_id=1)
        print("BIG_READ", "exception" if r.isError() else "answered")
        ok &= r.isError()
    except Exception as e:  # noqa: BLE001
        print("BIG_READ refused", type(e).__name__)
    # An unmapped address gives Illegal Data Address (exception code 2).
    r = c.read_input_registers(50, count=1, device_id=1)
    code = getattr(r, "exception_code", None)
    print("UNMAPPED", code)
    ok &= r.isError() and code == 2
    # A rate beyond max_rate_dps (20) is refused with Illegal Data Value (3).
    raw = 300000
    r = c.write_registers(2, [raw >> 16, raw & 0xFFFF], device_id=1)
    code = getattr(r, "exception_code", None)
    print("OVER_LIMIT", code)
    ok &= r.isError() and code == 3
    c.write_register(0, 0, device_id=1)
    c.close()
    print("OK" if ok else "FAILED")
    return 0 if ok else 1


sys.exit(main())
