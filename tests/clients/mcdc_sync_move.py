#!/usr/bin/env python3
"""A synchronous move of two Faulhaber MCDC 300x drives on one RS232 line, the way a driver of these drives
starts one. Written from the Communication and Function Manual (Motion Control Series MCBL/MCDC 300x RS) as
docs/protocols.md states it, and from nothing in gaze's code. Standard library only (termios).

The sequence, on a line at the given baud rate, 8N1:
  1. each node: ANSW2 (every command is confirmed with OK), POS (where it stands), EN, LR<steps>;
  2. NP on the first node (it answers `p` when its loaded target is reached);
  3. ANSW0 on the second node (only one drive on a shared line may send answers of its own);
  4. a broadcast M (no node number: every drive starts its move at the same instant), then read until the
     first node's `p` (its OK to M may come first);
  5. POS of each node, and ANSW2 on the second node again.

Commands are `[node]MNEMONIC[argument]` and CR; answers are ASCII and CR LF and carry no node number, so one
answer is awaited before the next command. Prints one JSON object on stdout."""

import argparse
import json
import os
import select
import sys
import termios
import time

RATES = {
    1200: termios.B1200,
    2400: termios.B2400,
    4800: termios.B4800,
    9600: termios.B9600,
    19200: termios.B19200,
    38400: termios.B38400,
    57600: termios.B57600,
    115200: termios.B115200,
}


class Line:
    """The serial line: raw 8N1 at `baud`, no flow control."""

    def __init__(self, path, baud):
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        attrs = termios.tcgetattr(self.fd)
        attrs[0] = 0  # iflag: no input processing
        attrs[1] = 0  # oflag: no output processing
        attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL  # cflag: 8 data bits, no parity, 1 stop bit
        attrs[3] = 0  # lflag: not canonical, no echo
        attrs[4] = attrs[5] = RATES[baud]
        attrs[6][termios.VMIN] = 0
        attrs[6][termios.VTIME] = 0
        termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        termios.tcflush(self.fd, termios.TCIOFLUSH)
        self.pending = b""
        self.received = []

    def send(self, text):
        os.write(self.fd, text.encode("ascii") + b"\r")
        termios.tcdrain(self.fd)

    def line(self, timeout):
        """The next answer line without its CR LF, or None if none came within `timeout` seconds."""
        end = time.monotonic() + timeout
        while b"\r\n" not in self.pending:
            left = end - time.monotonic()
            if left <= 0:
                return None
            ready, _, _ = select.select([self.fd], [], [], left)
            if ready:
                self.pending += os.read(self.fd, 256)
        raw, self.pending = self.pending.split(b"\r\n", 1)
        text = raw.decode("ascii", errors="replace")
        self.received.append(text)
        return text


class Client:
    def __init__(self, line, timeout):
        self.line = line
        self.timeout = timeout
        self.refused = []

    def confirmed(self, node, command, may_be_silent=False):
        """Sends a command and checks its OK. Whether a drive confirms the ANSW command itself is not in
        the manual's text as we have it: for those, no answer is accepted too."""
        sent = f"{node}{command}"
        self.line.send(sent)
        answer = self.line.line(0.3 if may_be_silent else self.timeout)
        if answer == "OK" or (answer is None and may_be_silent):
            return
        self.refused.append({"sent": sent, "answer": answer})

    def value(self, node, command):
        """Sends a query and returns its number (None if the answer was not one)."""
        sent = f"{node}{command}"
        self.line.send(sent)
        answer = self.line.line(self.timeout)
        try:
            return int(answer)
        except (TypeError, ValueError):
            self.refused.append({"sent": sent, "answer": answer})
            return None


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", required=True)
    ap.add_argument("--baud", type=int, default=9600, choices=sorted(RATES))
    ap.add_argument("--nodes", type=int, nargs=2, default=[1, 2], metavar="NODE")
    ap.add_argument("--steps", type=int, nargs=2, default=[3000, -2000], metavar="COUNTS")
    ap.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for an answer")
    ap.add_argument("--move-timeout", type=float, default=10.0, help="seconds to wait for p")
    args = ap.parse_args()

    line = Line(args.port, args.baud)
    c = Client(line, args.timeout)
    first, second = args.nodes
    start = {}
    for node, steps in zip(args.nodes, args.steps):
        c.confirmed(node, "ANSW2", may_be_silent=True)
        start[node] = c.value(node, "POS")
        c.confirmed(node, "EN")
        c.confirmed(node, f"LR{steps}")
    c.confirmed(first, "NP")
    c.confirmed(second, "ANSW0", may_be_silent=True)

    line.send("M")
    began = time.monotonic()
    notified = False
    confirmations = []
    while time.monotonic() - began < args.move_timeout:
        answer = line.line(args.move_timeout - (time.monotonic() - began))
        if answer == "p":
            notified = True
            break
        if answer is None:
            break
        if answer == "OK":
            confirmations.append(answer)
        else:
            c.refused.append({"sent": "M", "answer": answer})
    move_s = time.monotonic() - began

    end = {node: c.value(node, "POS") for node in args.nodes}
    c.confirmed(second, "ANSW2", may_be_silent=True)

    summary = {
        "port": args.port,
        "baud": args.baud,
        "nodes": args.nodes,
        "steps": dict(zip(map(str, args.nodes), args.steps)),
        "start": {str(n): p for n, p in start.items()},
        "end": {str(n): p for n, p in end.items()},
        "notified": notified,
        "move_s": round(move_s, 3),
        "m_confirmations": len(confirmations),
        "unknown_command": sum(1 for t in line.received if t == "Unknown command"),
        "refused": c.refused,
        "received": line.received,
    }
    json.dump(summary, sys.stdout)
    sys.stdout.write("\n")
    return 0 if notified and not c.refused else 1


if __name__ == "__main__":
    sys.exit(main())
