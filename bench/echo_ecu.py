"""A minimal OBD-II/UDS ECU that answers canned bytes: the transport's floor for
bench.service_bench.

``python -m bench.echo_ecu -i remote -c ws://127.0.0.1:54701/ [--request-id 0x7E1]`` answers
``01 0C``, ``03`` and ``09 02`` (OBD-II) and ``3E 00``, ``22 F1 90``, ``22 01 00 01 02 01 30``
``19 02 FF`` and ``19 0A`` (UDS) with fixed answers of the length and shape of the service's
on a healthy engine (single frames; the 20-byte VINs, the 12-byte live data, the 11-byte
list of the two DTCs a short drive cannot complete (P2227, P0071) and the 67-byte list of the
16 supported DTCs in a first frame and consecutive frames) through can-isotp's own
``CanStack`` on a python-can bus: the standard stack used the plainest way, with nothing
else in the process. The bus is opened with acceptance filters for its request ID (on a
python-can-remote hub they apply in the hub), as any ECU would.
"""

from __future__ import annotations

import argparse
import signal
import types

import can
import can.cli
import isotp

from service.bus.obd_server import isotp_params

ANSWERS = {
    b"\x01\x0c": bytes.fromhex("410c1a04"),
    b"\x03": bytes.fromhex("43010106"),
    b"\x09\x02": bytes.fromhex("490201") + b"WF0XXXGCDX1234567",
    b"\x3e\x00": bytes.fromhex("7e00"),
    b"\x22\xf1\x90": bytes.fromhex("62f190") + b"WF0XXXGCDX1234567",
    b"\x22\x01\x00\x01\x02\x01\x30": bytes.fromhex("620100180601023390013000"),
    b"\x19\x02\xff": bytes.fromhex("5902ff222764500071645000686450"),
    b"\x19\x0a": bytes.fromhex(
        "590aff22797a00040192000106640001116400c100870011100000111100"
        "002226290022276450222816002229170022302f00"
        "0070290000716450007216000073170000742f00"
        "00686450"
    ),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    can.cli.add_bus_arguments(parser)
    parser.add_argument("--request-id", type=lambda t: int(t, 0), default=0x7E1)
    parser.add_argument("--response-id", type=lambda t: int(t, 0), default=0x7E9)
    args = parser.parse_args(argv)
    args.can_filters = [{"can_id": args.request_id, "can_mask": 0x7FF, "extended": False}]
    bus = can.cli.create_bus_from_namespace(args)
    address = isotp.Address(
        isotp.AddressingMode.Normal_11bits, txid=args.response_id, rxid=args.request_id
    )
    stack = isotp.CanStack(bus, address=address, params=isotp_params())
    running = [True]

    def on_signal(_signum: int, _frame: types.FrameType | None) -> None:
        running[0] = False

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    stack.start()
    print(f"echo ECU: 0x{args.request_id:03X} -> 0x{args.response_id:03X}", flush=True)
    try:
        while running[0]:
            request = stack.recv(block=True, timeout=0.2)
            if request is not None:
                stack.send(ANSWERS.get(bytes(request), bytes([0x7F, request[0], 0x11])))
    finally:
        stack.stop()
        bus.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
