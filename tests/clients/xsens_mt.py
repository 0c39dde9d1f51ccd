#!/usr/bin/env python3
"""A stand-alone client of an Xsens MTx (legacy MT binary protocol), written from the MT manual's
description of the protocol only (docs/protocols.md, Xsens MTx), with nothing of gaze's code: Python 3 and
its standard library (termios, os, select).

It configures itself the usual way: GoToConfig, ReqDID, [SetBaudrate + Reset + WakeUpAck at the new
rate], [SetOutputMode / SetOutputSettings / SetPeriod / SetOutputSkipFactor as asked], ReqConfiguration,
whose 118-byte Configuration gives the output mode, settings and MTData length it then decodes with, then
GoToMeasurement, and reads N MTData frames (or polls them with ReqData when the skip factor is 0xFFFF). It
checks every checksum, every frame's length against the Configuration's and against the manual's layout,
the sample counter's continuity, and what the values say (gravity, a unit orientation), and prints a JSON
summary on stdout. On a refusal or a silence it prints {"error": ...} and exits 1.

    xsens_mt.py --port /dev/ttyUSB0 [--baud 115200] [--frames 120] [--switch-baud 921600]
                [--mode 0x0006] [--settings 0x00000001] [--period 1152] [--skip-factor 0]
"""

import argparse
import json
import math
import os
import select
import struct
import sys
import termios
import time

PREAMBLE = 0xFA
BID = 0xFF  # the master device: how a single MT is addressed

# Message ids; the device acknowledges MID with MID + 1.
REQ_DID = 0x00
SET_PERIOD = 0x04
REQ_CONFIGURATION = 0x0C
GO_TO_MEASUREMENT = 0x10
SET_BAUDRATE = 0x18
GO_TO_CONFIG = 0x30
MT_DATA = 0x32
REQ_DATA = 0x34
WAKE_UP = 0x3E
WAKE_UP_ACK = 0x3F
RESET = 0x40
ERROR = 0x42
SET_OUTPUT_MODE = 0xD0
SET_OUTPUT_SETTINGS = 0xD2
SET_OUTPUT_SKIP_FACTOR = 0xD4

BAUD_CODES = {921600: 0x80, 460800: 0x00, 230400: 0x01, 115200: 0x02, 76800: 0x03, 57600: 0x04,
              38400: 0x05, 28800: 0x06, 19200: 0x07, 14400: 0x08, 9600: 0x09, 4800: 0x0B}
SPEEDS = {b: getattr(termios, "B%d" % b) for b in BAUD_CODES if hasattr(termios, "B%d" % b)}

# OutputMode and OutputSettings bits.
M_TEMP, M_CALIB, M_ORIENT, M_AUX, M_STATUS, M_RAW = 0x0001, 0x0002, 0x0004, 0x0008, 0x0800, 0x4000
S_COUNTER, S_TIMESTAMP = 0x0001, 0x0003
S_NO_ACC, S_NO_GYR, S_NO_MAG = 0x0010, 0x0020, 0x0040
S_FORMAT, S_FIXED = 0x0300, 0x0100
S_NO_AIN1, S_NO_AIN2 = 0x0400, 0x0800
GRAVITY = 9.81


class DeviceError(Exception):
    pass


def frame(mid, data=b""):
    body = bytes([BID, mid])
    body += bytes([len(data)]) if len(data) < 0xFF else b"\xff" + struct.pack(">H", len(data))
    body += data
    return bytes([PREAMBLE]) + body + bytes([(-sum(body)) & 0xFF])


class Line:
    """The serial line: raw 8N1 at a rate, messages in and out."""

    def __init__(self, path, baud):
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        self.buf = bytearray()
        self.bad_checksums = 0
        self.skipped_bytes = 0
        self.last_read = 0.0
        self.set_baud(baud)
        termios.tcflush(self.fd, termios.TCIFLUSH)

    def set_baud(self, baud):
        if baud not in SPEEDS:
            raise DeviceError("no termios speed for %d baud" % baud)
        iflag, oflag, cflag, lflag, _, _, cc = termios.tcgetattr(self.fd)
        cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | getattr(termios, "CRTSCTS", 0))
        cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL
        cc[termios.VMIN] = 0
        cc[termios.VTIME] = 0
        termios.tcsetattr(self.fd, termios.TCSANOW,
                          [0, 0, cflag, 0, SPEEDS[baud], SPEEDS[baud], cc])
        self.baud = baud

    def send(self, mid, data=b""):
        os.write(self.fd, frame(mid, data))

    def _parse(self):
        """The next checked message in the buffer: (mid, data), or None."""
        while True:
            i = self.buf.find(bytes([PREAMBLE, BID]))
            if i < 0:
                keep = 1 if self.buf[-1:] == bytes([PREAMBLE]) else 0
                self.skipped_bytes += len(self.buf) - keep
                del self.buf[:len(self.buf) - keep]
                return None
            self.skipped_bytes += i
            del self.buf[:i]
            if len(self.buf) < 4:
                return None
            head, length = 4, self.buf[3]
            if length == 0xFF:
                if len(self.buf) < 6:
                    return None
                head, length = 6, (self.buf[4] << 8) | self.buf[5]
            total = head + length + 1
            if len(self.buf) < total:
                return None
            if sum(self.buf[1:total]) & 0xFF == 0:
                mid, data = self.buf[2], bytes(self.buf[head:total - 1])
                del self.buf[:total]
                return mid, data
            # A bad checksum: drop the preamble only; a message may begin inside.
            self.bad_checksums += 1
            self.skipped_bytes += 1
            del self.buf[:1]

    def receive(self, deadline):
        """The next message before `deadline` (time.monotonic()): (mid, data, arrival), or None."""
        while True:
            m = self._parse()
            if m is not None:
                return m[0], m[1], self.last_read
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            ready, _, _ = select.select([self.fd], [], [], left)
            if ready:
                chunk = os.read(self.fd, 4096)
                self.last_read = time.monotonic()
                self.buf += chunk

    def request(self, mid, data=b"", attempts=10, timeout=0.2):
        """Sends `mid` until its acknowledgement comes; returns the acknowledgement's data."""
        for _ in range(attempts):
            self.send(mid, data)
            deadline = time.monotonic() + timeout
            while True:
                m = self.receive(deadline)
                if m is None:
                    break
                if m[0] == mid + 1:
                    return m[1]
                if m[0] == ERROR:
                    code = m[1][0] if m[1] else None
                    raise DeviceError("message 0x%02X refused with error %s" % (
                        mid, "0x%02X" % code if code is not None else "without a code"))
                # Anything else (MTData still streaming, a WakeUp) is not the answer.
        raise DeviceError("no answer to message 0x%02X after %d attempts" % (mid, attempts))


def parse_configuration(c):
    if len(c) != 118:
        raise DeviceError("a Configuration of %d bytes, not 118" % len(c))
    (master, period, skip, _sync_mode, _sync_skip, _sync_offset, _date, _time, _host, _client,
     devices, device_id, length, mode, settings, _reserved) = struct.unpack(
        ">IHHHHI8s8s32s32sHIHHI8s", c)
    return {"master_id": "%08X" % master, "period": period, "skip_factor": skip,
            "devices": devices, "device_id": "%08X" % device_id, "data_length": length,
            "mode": mode, "settings": settings}


class Layout:
    """Where each group sits in MTData for an output mode and settings, as the manual orders them."""

    def __init__(self, mode, settings):
        if settings & S_FORMAT not in (0, S_FIXED):
            raise DeviceError("data format 0x%03X is not decoded here" % (settings & S_FORMAT))
        self.fixed = settings & S_FORMAT == S_FIXED
        at = 0
        self.raw = self.temp = self.acc = self.gyr = self.mag = self.orient = None
        self.counter = None
        if mode & M_RAW:
            self.raw, at = at, at + 20
        if mode & M_TEMP:
            self.temp, at = at, at + 4
        if mode & M_CALIB:
            for name, off in (("acc", S_NO_ACC), ("gyr", S_NO_GYR), ("mag", S_NO_MAG)):
                if not settings & off:
                    setattr(self, name, at)
                    at += 12
        self.form = None
        if mode & M_ORIENT:
            self.form = {0: "quaternion", 1: "euler", 2: "matrix"}.get((settings >> 2) & 3)
            if self.form is None:
                raise DeviceError("orientation mode 3 does not exist")
            self.orient = at
            at += {"quaternion": 16, "euler": 12, "matrix": 36}[self.form]
        if mode & M_AUX:
            at += 2 * ((not settings & S_NO_AIN1) + (not settings & S_NO_AIN2))
        if mode & M_STATUS:
            at += 1
        if settings & S_TIMESTAMP == S_COUNTER:
            self.counter, at = at, at + 2
        self.length = at

    def reals(self, data, at, n):
        if self.fixed:
            return [v / 2.0 ** 20 for v in struct.unpack_from(">%di" % n, data, at)]
        return list(struct.unpack_from(">%df" % n, data, at))

    def rotation(self, data):
        """The orientation as R (sensor to earth), rows."""
        if self.form == "quaternion":
            w, x, y, z = self.reals(data, self.orient, 4)
            return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
        if self.form == "euler":
            r, p, y = (math.radians(v) for v in self.reals(data, self.orient, 3))
            cr, sr, cp, sp, cy, sy = (math.cos(r), math.sin(r), math.cos(p), math.sin(p),
                                      math.cos(y), math.sin(y))
            # R = Rz(yaw) Ry(pitch) Rx(roll)
            return [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                    [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                    [-sp, cp * sr, cp * cr]]
        m = self.reals(data, self.orient, 9)  # a..i, row by row
        return [m[0:3], m[3:6], m[6:9]]


class Stats:
    def __init__(self, layout):
        self.layout = layout
        self.frames = self.length_mismatches = self.counter_gaps = 0
        self.first = self.last = None
        self.arrivals = []
        self.acc_norm = []
        self.orientation_error = 0.0
        self.up_error = 0.0

    def add(self, data, arrival):
        l = self.layout
        if len(data) != l.length:
            self.length_mismatches += 1
            return
        self.frames += 1
        self.arrivals.append(arrival)
        if l.counter is not None:
            c = struct.unpack_from(">H", data, l.counter)[0]
            if self.last is not None and (c - self.last) & 0xFFFF != 1:
                self.counter_gaps += 1
            if self.first is None:
                self.first = c
            self.last = c
        acc = l.reals(data, l.acc, 3) if l.acc is not None else None
        if acc:
            self.acc_norm.append(math.sqrt(sum(a * a for a in acc)))
        if l.form:
            r = l.rotation(data)
            # R is a rotation: R Rᵀ = I.
            for i in range(3):
                for j in range(3):
                    dot = sum(r[i][k] * r[j][k] for k in range(3))
                    self.orientation_error = max(self.orientation_error, abs(dot - (i == j)))
            if acc:
                # At rest in position the measured specific force, turned into the earth frame, is up.
                up = [sum(r[i][k] * acc[k] for k in range(3)) for i in range(3)]
                self.up_error = max(self.up_error, math.dist(up, [0.0, 0.0, GRAVITY]))

    def summary(self):
        span = self.arrivals[-1] - self.arrivals[0] if len(self.arrivals) > 1 else 0.0
        return {
            "frames": self.frames,
            "length_mismatches": self.length_mismatches,
            "counter_gaps": self.counter_gaps,
            "first_counter": self.first,
            "last_counter": self.last,
            "rate_hz": (len(self.arrivals) - 1) / span if span > 0 else None,
            "acc_norm_min": min(self.acc_norm) if self.acc_norm else None,
            "acc_norm_max": max(self.acc_norm) if self.acc_norm else None,
            "orientation": self.layout.form,
            "orientation_error": self.orientation_error,
            "up_error": self.up_error,
        }


def switch_baud(line, baud):
    """SetBaudrate, then Reset: the device takes the rate at its reset; answer its WakeUp there."""
    if baud not in BAUD_CODES:
        raise DeviceError("%d is not a rate of an MTx" % baud)
    line.request(SET_BAUDRATE, bytes([BAUD_CODES[baud]]))
    line.request(RESET)
    line.set_baud(baud)
    deadline = time.monotonic() + 2.0
    while True:
        m = line.receive(deadline)
        if m is None:
            raise DeviceError("no WakeUp at %d baud after the Reset" % baud)
        if m[0] == WAKE_UP:
            line.send(WAKE_UP_ACK)
            return


def run(args):
    line = Line(args.port, args.baud)
    line.request(GO_TO_CONFIG)
    device_id = line.request(REQ_DID)
    if args.switch_baud:
        switch_baud(line, args.switch_baud)
        line.request(GO_TO_CONFIG)
    if args.mode is not None:
        line.request(SET_OUTPUT_MODE, struct.pack(">H", args.mode))
    if args.settings is not None:
        line.request(SET_OUTPUT_SETTINGS, struct.pack(">I", args.settings))
    if args.period is not None:
        line.request(SET_PERIOD, struct.pack(">H", args.period))
    if args.skip_factor is not None:
        line.request(SET_OUTPUT_SKIP_FACTOR, struct.pack(">H", args.skip_factor))
    config = parse_configuration(line.request(REQ_CONFIGURATION))
    layout = Layout(config["mode"], config["settings"])
    stats = Stats(layout)
    line.request(GO_TO_MEASUREMENT)
    polled = config["skip_factor"] == 0xFFFF
    deadline = time.monotonic() + args.timeout
    while stats.frames + stats.length_mismatches < args.frames:
        if polled:
            line.send(REQ_DATA)
        m = line.receive(min(deadline, time.monotonic() + 1.0))
        if m is None:
            if time.monotonic() >= deadline or not polled:
                raise DeviceError("%d of %d MTData frames in time" % (stats.frames, args.frames))
            continue
        if m[0] == MT_DATA:
            stats.add(m[1], m[2])
        elif m[0] == ERROR:
            raise DeviceError("error 0x%02X while measuring" % m[1][0])
    line.request(GO_TO_CONFIG)
    out = {"device_id": "%08X" % struct.unpack(">I", device_id)[0], "baud": line.baud,
           "configuration": config, "layout_length": layout.length, "polled": polled,
           "bad_checksums": line.bad_checksums, "skipped_bytes": line.skipped_bytes}
    out.update(stats.summary())
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--port", required=True)
    p.add_argument("--baud", type=int, default=115200)
    p.add_argument("--frames", type=int, default=120)
    p.add_argument("--switch-baud", type=int)
    p.add_argument("--mode", type=lambda v: int(v, 0))
    p.add_argument("--settings", type=lambda v: int(v, 0))
    p.add_argument("--period", type=int, help="ticks of 1/115200 s")
    p.add_argument("--skip-factor", type=int, help="65535: poll with ReqData")
    p.add_argument("--timeout", type=float, default=30.0, help="for all the frames, s")
    args = p.parse_args()
    try:
        print(json.dumps(run(args), sort_keys=True))
    except (DeviceError, OSError) as e:
        print(json.dumps({"error": str(e)}))
        sys.exit(1)


if __name__ == "__main__":
    main()
