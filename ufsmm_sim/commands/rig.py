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


def register(subparsers) -> None:
    parser = subparsers.add_parser("rig", help="check or emulate the rig's coil-driver board")
    sub = parser.add_subparsers(dest="rig_command", metavar="ACTION", required=True)
    check = sub.add_parser("check", help="handshake, limits, status and a short current pulse")
    check.add_argument("--port", required=True, help="serial URL (/dev/ttyACM0, socket://h:p)")
    check.add_argument("--pulse-mA", type=int, default=200, help="pulse current (default 200)")
    check.add_argument("--pulse-s", type=float, default=0.2, help="pulse length (default 0.2)")
    check.set_defaults(func=_check)
    emu = sub.add_parser("emulate", help="run an emulated coil-driver board on a pty")
    emu.add_argument("--driver", choices=["ufsmm", "legacy"], default="ufsmm")
    emu.add_argument("--link", help="also symlink this path to the pty")
    emu.set_defaults(func=_emulate)


def _check(args: argparse.Namespace) -> int:
    import time

    from ufsmm_sim.errors import SafetyError
    from ufsmm_sim.rig import protocol as p
    from ufsmm_sim.rig.driver import CoilDriver

    if not 0 < args.pulse_mA <= 1000 or not 0 < args.pulse_s <= 2.0:
        print("rig check: the pulse must be 1-1000 mA and at most 2 s (a safe check)")
        return 2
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

    if args.driver == "legacy":
        from ufsmm_sim.rig.legacy import LegacyBoardEmulator

        board = LegacyBoardEmulator()
        port = board.port
        if args.link:
            if os.path.lexists(args.link):
                os.unlink(args.link)
            os.symlink(port, args.link)
    else:
        from ufsmm_sim.errors import ConfigError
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
