#!/usr/bin/env python3
"""Independent Modbus TCP peer: a tiny turntable controller written with pymodbus, serving the
register map of devices/virtual-modbus-tcp.toml. Used by tests/modbus_interop.rs to test our
Modbus client adapter against an implementation this project did not write.

Prints `PORT <n>` once listening on 127.0.0.1, logs every write it receives as
`WRITE <address> <values...>`, and exits after --seconds (bounded) or on stdin EOF.
"""
import argparse, asyncio, logging, math, socket, sys, time

logging.disable(logging.WARNING)
from pymodbus.constants import ExcCodes
from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import SimData, SimDevice
from pymodbus.simulator.simutils import DataType

IDENTITY = "pymodbus turntable peer"
state = {"run": 0, "setpoint_raw": 0, "angle_deg": 0.0, "t": time.monotonic(), "hr": [0] * 200}


def s32(hi, lo):
    v = (hi << 16) | lo
    return v - (1 << 32) if v & 0x80000000 else v


def advance():
    now = time.monotonic()
    dt, state["t"] = now - state["t"], now
    rate = state["setpoint_raw"] * 1e-4 if state["run"] else 0.0
    state["angle_deg"] = (state["angle_deg"] + rate * dt) % 360.0
    return rate


def input_image():
    rate = advance()
    regs = [0] * 200
    r = int(round(rate / 1e-4)) & 0xFFFFFFFF
    regs[0], regs[1] = r >> 16, r & 0xFFFF
    a = int(round(state["angle_deg"] / 1e-7)) & 0xFFFFFFFF
    regs[2], regs[3] = a >> 16, a & 0xFFFF
    regs[4] = 1  # zero pulse seen
    regs[5] = 0  # no faults
    b = IDENTITY.encode().ljust(32, b"\0")
    for i in range(16):
        regs[10 + i] = (b[2 * i] << 8) | b[2 * i + 1]
    return regs


async def action(fc, start, address, count, current, set_values):
    if fc == 4:
        img = input_image()
        for i in range(len(current)):
            if 0 <= start + i < len(img):
                current[i] = img[start + i]
    elif fc in (6, 16) and set_values is not None:
        print("WRITE", address, *set_values, flush=True)
        for i, v in enumerate(set_values):
            state["hr"][address + i] = v
        advance()
        state["run"] = state["hr"][0]
        state["setpoint_raw"] = s32(state["hr"][2], state["hr"][3])
    return None


async def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=30.0)
    args = ap.parse_args()
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    device = SimDevice(
        id=1,
        simdata=(
            [SimData(0, count=16, values=False, datatype=DataType.BITS)],
            [SimData(0, count=16, values=False, datatype=DataType.BITS)],
            [SimData(0, count=200, values=0, datatype=DataType.REGISTERS)],
            [SimData(0, count=200, values=0, datatype=DataType.REGISTERS)],
        ),
        action=action,
    )
    server = ModbusTcpServer(device, address=("127.0.0.1", port))
    await server.serve_forever(background=True)
    print("PORT", port, flush=True)
    loop = asyncio.get_running_loop()
    eof = loop.run_in_executor(None, sys.stdin.read)
    try:
        await asyncio.wait_for(eof, timeout=args.seconds)
    except asyncio.TimeoutError:
        pass
    await server.shutdown()


asyncio.run(main())
