"""``ufsmm-sim rig``: talk to (or emulate) the coil-driver board.

- ``rig check --port URL``: HELLO, limits, STATUS, then a short safe pulse on each coil
  (default 200 mA for 0.2 s) read back through STATUS; exit 0 if all is as expected, else 1.
- ``rig emulate [--driver legacy]``: start the emulated board (the real firmware in simavr,
  or the Python emulator of the legacy board), print its port, run until Ctrl-C / SIGTERM,
  then stop it cleanly (no simavr process is left behind). From an installed package the
  firmware is built on first use into a user cache (``ufsmm_sim.rig.emulator``).
"""

from __future__ import annotations

import argparse

from ufsmm_sim.commands import args as argtypes


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "rig",
        help="check or emulate the rig's coil-driver board",
        description="Talk to the coil-driver board: 'rig check' runs a handshake, reads the "
        "limits and status, and pulses each coil briefly; 'rig emulate' runs an emulated board "
        "(the real firmware in simavr, or the legacy board in Python) on a pty.",
    )
    sub = parser.add_subparsers(dest="rig_command", metavar="ACTION", required=True)
    check = sub.add_parser(
        "check",
        help="handshake, limits, status and a short current pulse",
        description="HELLO, limits, STATUS, then a short safe pulse on each coil read back "
        "through STATUS. Exit status 0 when all is as expected, 1 otherwise, 2 invalid input.",
    )
    check.add_argument("--port", required=True, help="serial URL (/dev/ttyACM0, socket://h:p)")
    check.add_argument(
        "--pulse-mA",
        type=argtypes.Int("mA", ge=1, le=1000),
        default=200,
        help="pulse current, 1-1000 mA (default 200)",
    )
    check.add_argument(
        "--pulse-s",
        type=argtypes.Real("s", gt=0, le=2.0),
        default=0.2,
        help="pulse length, at most 2 s (default 0.2)",
    )
    check.set_defaults(func=_check)
    emu = sub.add_parser(
        "emulate",
        help="run an emulated coil-driver board on a pty",
        description="Start an emulated coil-driver board, print 'PORT <pty>' and run until "
        "Ctrl-C. --driver ufsmm runs the real firmware in simavr (needs avr-gcc and simavr); "
        "--driver legacy the Python emulator of the legacy board.",
    )
    emu.add_argument(
        "--driver",
        choices=["ufsmm", "legacy"],
        default="ufsmm",
        help="which board to emulate (default ufsmm)",
    )
    emu.add_argument(
        "--link",
        type=argtypes.OutputFile("symlink to the pty"),
        help="also symlink this path to the pty (an existing symlink there is replaced)",
    )
    emu.set_defaults(func=_emulate)


def _check(args: argparse.Namespace) -> int:
    import time

    from ufsmm_sim.errors import SafetyError
    from ufsmm_sim.rig import protocol as p
    from ufsmm_sim.rig.driver import CoilDriver

    ok = True
    try:
        with CoilDriver(args.port) as drv:
            h = drv.hello
            print(
                f"HELLO  protocol v{h.protocol_version}, firmware "
                f"{'.'.join(map(str, h.firmware_version))}, {h.n_coils} coils"
            )
            print(
                f"LIMITS {h.coil_limit_mA} mA/coil, {h.total_limit_mA} mA total, slew "
                f"{h.slew_mA_per_s} mA/s, watchdog {h.watchdog_ms} ms, PWM full scale "
                f"{h.pwm_fullscale_mA} mA, reset cause 0x{h.reset_cause:02X}"
            )
            st = drv.get_status()
            print(
                f"STATUS armed={st.armed} faults={p.fault_names(st.faults)} "
                f"uptime={st.uptime_ms} ms bad_frames={st.bad_frames}"
            )
            drv.arm(clear_faults=True)
            settle = args.pulse_mA / (h.slew_mA_per_s / 1000.0) / 1000.0 + 0.02
            for k, name in enumerate(["+x", "-x", "+y", "-y"]):
                cmd = [0, 0, 0, 0]
                cmd[k] = args.pulse_mA
                drv.set_currents_mA(cmd)
                time.sleep(max(settle, args.pulse_s))
                got = drv.get_status().measured_mA
                drv.set_currents_mA((0, 0, 0, 0))
                time.sleep(settle)
                good = tuple(got) == tuple(cmd)
                ok &= good
                print(
                    f"PULSE  coil {name}: {args.pulse_mA} mA -> measured {list(got)} mA "
                    f"{'ok' if good else 'MISMATCH'}"
                )
            st = drv.get_status()
            ok &= st.measured_mA == (0, 0, 0, 0) and not st.latched
            print(f"END    measured={list(st.measured_mA)} faults={p.fault_names(st.faults)}")
    except SafetyError as exc:  # LinkError included
        print(f"rig check: FAILED: {exc}")
        return 1
    print("rig check: OK" if ok else "rig check: FAILED")
    return 0 if ok else 1


def _emulate(args: argparse.Namespace) -> int:
    """Run the emulated board until SIGINT (Ctrl-C), SIGTERM or SIGHUP, then stop it (and
    its simavr process) and remove the link; exit 0. Exit 1 if the emulator dies by
    itself, 2 (ConfigError) if it cannot be built (the message names what to install)."""
    import os
    import signal
    import time

    from ufsmm_sim.errors import ConfigError

    if args.link and os.path.lexists(args.link) and not os.path.islink(args.link):
        # never delete a user's file to make room for the link
        raise ConfigError(
            f"--link {args.link}: a file is there; allowed: a new path or an existing symlink"
        )
    if args.link:
        os.makedirs(os.path.dirname(os.path.abspath(args.link)), exist_ok=True)
    if args.driver == "legacy":
        from ufsmm_sim.rig.legacy import LegacyBoardEmulator

        board = LegacyBoardEmulator()
        port = board.port
        if args.link:
            if os.path.lexists(args.link):
                os.unlink(args.link)
            os.symlink(port, args.link)
    else:
        from ufsmm_sim.rig.emulator import EmulatorError, FirmwareEmulator

        board = FirmwareEmulator(link=args.link)
        try:
            port = board.start()
        except EmulatorError as exc:  # missing toolchain or sources: a clear message, exit 2
            raise ConfigError(str(exc)) from exc
    received: list[int] = []

    def on_signal(signum, frame) -> None:
        del frame
        received.append(signum)

    stops = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    previous = {s: signal.signal(s, on_signal) for s in stops}
    status = 0
    try:
        print(f"PORT {port}", flush=True)
        print(f"emulated {args.driver} board running; Ctrl-C (or SIGTERM) stops it", flush=True)
        while not received:
            time.sleep(0.1)
            if args.driver == "ufsmm" and not board.running and not received:
                print("emulator exited by itself", flush=True)
                status = 1
                break
    finally:
        board.stop() if args.driver == "ufsmm" else board.close()
        if args.driver == "legacy" and args.link and os.path.islink(args.link):
            os.unlink(args.link)
        for s, h in previous.items():
            signal.signal(s, h)
    if args.driver == "ufsmm" and status:
        print(board.exit_message, flush=True)
    if received:
        print(f"stopped ({signal.Signals(received[0]).name})", flush=True)
    return status
