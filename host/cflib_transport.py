"""The commander's transport over cflib: real radios (``radio://``), USB, and the bridge (``udp://``).

One ``Crazyflie`` per module URI, connected in parallel with a TOC cache (the
second connection skips the TOC download); app-channel packets both ways.
Modules whose URIs share a dongle, channel and data rate (or, over the
bridge, a radio and its broadcast endpoint) form one channel: beacons and
poses go to them as one broadcast through cflib's low-level Crazyradio driver
(:mod:`hmodquad.radio_broadcast`; cflib itself has none, its issue #472);
elsewhere, or with ``broadcast=False``, they are unicast to each module.
Requests and replies are always unicast.

Platform arming (the Bolt's ``CONFIG_MOTORS_REQUIRE_ARMING``) goes through
``cf.supervisor.send_arming_request``; :meth:`close` disarms every module
before closing its link, whatever happened before.

A module that stops answering (a board browned out, out of range) must not hold the host: cflib's radio link
has a one-packet queue that its thread empties only after an acknowledged send (``radiodriver.py``: the
``Queue(1)``, ``_RadioDriverThread.run``), and ``RadioDriver.send_packet`` waits up to 2 s for room in it, the
caller's thread blocked (the commander's, which streams every module's poses). So :meth:`send` puts an
app-channel packet into that queue itself, without blocking, for at most :data:`STALL_S`; then the packet is
dropped (:attr:`dropped`) and so is every packet to that module until its link takes one (its module answered
again). cflib itself calls the link
lost after 100 sends in a row unanswered.

Parameters are written with :meth:`set_param`, which reads the value back: the
firmware echoes a write with the value written before the parameter's callback
runs, so a callback that refuses the value and puts the old one back
(``param_logic.c``; the app does so for every gain or limit the core refuses)
is invisible until the parameter is read again.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from .battery_guard import PowerReading
from .mocap import host_clock_us
from .protocol import Emergency
from .radio_broadcast import (BroadcastError, Broadcaster, RadioBroadcaster, UdpBroadcaster, group_links, parse_link,
                              stamp)  # fmt: skip
from .transport import Channel

DEFAULT_CACHE = Path.home() / ".cache" / "hmodquad" / "cflib-toc"
STALL_S = 0.02  # the longest send() waits for a radio link to take its last packet (a live one: its next turn)
OWED_WAIT_S = 0.5  # the longest close() waits for a link to take an EMERGENCY it had no room for


class ConnectError(RuntimeError):
    """One or more modules could not be connected; the message names them."""


class ParamError(RuntimeError):
    """A parameter the module lacks, or a write it did not keep; the message names the value in effect."""


def _init_drivers() -> None:
    import cflib.crtp

    if not getattr(_init_drivers, "done", False):  # init_drivers() twice duplicates the driver list
        cflib.crtp.init_drivers()
        _init_drivers.done = True  # type: ignore[attr-defined]


class _LogRead:
    """One log block of read_log: its newest sample and when it arrived (monotonic s)."""

    def __init__(self, conf: object) -> None:
        self.conf = conf
        self.arrived = -1.0
        self.values: dict[str, float] = {}
        self.cond = threading.Condition()

    def take(self, _t: int, data: dict, _c: object) -> None:
        with self.cond:
            self.arrived, self.values = time.monotonic(), {k: float(v) for k, v in data.items()}
            self.cond.notify_all()

    def after(self, t: float, timeout_s: float, missing: str) -> dict[str, float]:
        with self.cond:
            if not self.cond.wait_for(lambda: self.arrived > t, timeout_s):
                raise ParamError(missing)
            return dict(self.values)


class CflibTransport:
    def __init__(
        self,
        uris: Sequence[str],
        *,
        cache_dir: Path | None = DEFAULT_CACHE,
        connect_timeout_s: float = 20.0,
        names: Sequence[str] | None = None,
        broadcast: bool = True,
    ) -> None:
        from cflib.crazyflie import Crazyflie

        _init_drivers()
        if not uris:
            raise ConnectError("no module URIs given")
        try:
            self.links = [parse_link(u) for u in uris]
        except ValueError as e:
            raise ConnectError(str(e)) from None
        self.uris = [link.uri for link in self.links]  # as cflib takes them
        self.names = list(names) if names is not None else [f"module {i + 1}" for i in range(len(uris))]
        if cache_dir is not None:
            cache_dir.mkdir(parents=True, exist_ok=True)
        cache = str(cache_dir) if cache_dir is not None else None
        self._rx: queue.Queue[tuple[int, bytes]] = queue.Queue()
        self.cfs = [Crazyflie(rw_cache=cache) for _ in self.uris]
        self._lost: dict[int, str] = {}
        self._platform_armed = [False] * len(self.uris)
        self._closed = False
        self.dropped = [0] * len(self.uris)  # packets not sent: the module's link had not taken the last one
        self._stalled: dict[int, int] = {}  # module -> its link's queue's put count when it stalled (below)
        self._owed: dict[int, bytes] = {}  # module -> an EMERGENCY dropped: put as soon as its link has room
        for i, cf in enumerate(self.cfs):
            cf.appchannel.packet_received.add_callback(lambda data, i=i: self._rx.put((i, bytes(data))))
            cf.connection_lost.add_callback(lambda uri, msg, i=i: self._lost.__setitem__(i, str(msg)))
        self._vbat: list[float | None] = [None] * len(self.uris)
        self._power: list[PowerReading | None] = [None] * len(self.uris)
        self._log_reads: dict[tuple[int, tuple[str, ...]], _LogRead] = {}
        self.channels, self.warnings = group_links(self.links, broadcast)
        self._broadcasters: list[Broadcaster | None] = []
        try:
            for k, c in enumerate(self.channels):  # before the links connect: cflib's radio is wrapped unused
                self._broadcasters.append(self._broadcaster(k, c) if c.broadcast else None)
            self._connect_all(connect_timeout_s)
        except BaseException:
            self.close()
            raise
        for i in range(len(self.uris)):
            self._watch_battery(i)

    def _broadcaster(self, k: int, c: Channel) -> Broadcaster | None:
        link = self.links[c.modules[0]]
        assert link.group is not None
        if link.group[0] == "udp":
            assert link.broadcast_port is not None
            return UdpBroadcaster(link.host, link.broadcast_port, host_clock_us)
        assert link.tuning is not None
        channel, rate = link.tuning
        try:
            return RadioBroadcaster(int(str(link.group[1])), channel, rate, host_clock_us)
        except (BroadcastError, ValueError) as e:
            self.warnings.append(f"{c.name}: no broadcast ({e}); unicast to each of its modules")
            self.channels[k] = Channel(c.modules, False, c.radio, c.name)
            return None

    def _watch_battery(self, i: int) -> None:
        """Log pm.vbat and pm.state at 1 Hz where the firmware has them (a board, the bridge's endpoints, the
        firmware in the loop): the status line and fly's battery guard (host/battery_guard.py)."""
        from cflib.crazyflie.log import LogConfig

        toc = self.cfs[i].log.toc
        pm = toc.toc.get("pm", {}) if toc is not None else {}
        if "vbat" not in pm:  # (the lookup by name prints when missing)
            return
        conf = LogConfig(name="hmq_battery", period_in_ms=1000)
        conf.add_variable("pm.vbat", "float")
        if "state" in pm:
            conf.add_variable("pm.state", "int8_t")

        def got(_t: int, data: dict[str, float], _c: object, i: int = i) -> None:
            self._vbat[i] = float(data["pm.vbat"])
            state = data.get("pm.state")
            old = self._power[i]
            self._power[i] = PowerReading(float(data["pm.vbat"]), None if state is None else int(state),
                                          1 if old is None else old.count + 1)  # fmt: skip

        conf.data_received_cb.add_callback(got)
        try:
            self.cfs[i].log.add_config(conf)
            conf.start()
        except (KeyError, AttributeError):
            pass  # no battery reading: the status line shows none, the guard judges nothing

    def battery(self) -> list[float | None]:
        """Each module's battery voltage (V), None where unknown."""
        return list(self._vbat)

    def power(self) -> list[PowerReading | None]:
        """Each module's newest pm.vbat and pm.state sample, None before the first."""
        return list(self._power)

    def low_voltage(self, module: int) -> float | None:
        """The module's pm.lowVoltage (V), None where its firmware has none or it does not answer."""
        if not self.has_param(module, "pm.lowVoltage"):
            return None
        try:
            return self.get_param(module, "pm.lowVoltage")
        except ParamError:
            return None

    def _connect_one(self, i: int, timeout_s: float) -> str | None:
        cf, uri = self.cfs[i], self.uris[i]
        done, failure = threading.Event(), []
        cf.fully_connected.add_callback(lambda _uri: done.set())
        cf.connection_failed.add_callback(lambda _uri, msg: (failure.append(str(msg)), done.set()))
        cf.open_link(uri)
        if not done.wait(timeout_s):
            return f"no answer within {timeout_s:g} s"
        return failure[0].splitlines()[0] if failure else None

    def _connect_all(self, timeout_s: float) -> None:
        with ThreadPoolExecutor(max_workers=len(self.uris)) as pool:
            results = list(pool.map(lambda i: self._connect_one(i, timeout_s), range(len(self.uris))))
        failed = [(i, r) for i, r in enumerate(results) if r is not None]
        if failed:
            raise ConnectError(
                "; ".join(f"{self.names[i]} ({self.uris[i]}): cannot connect: {why}" for i, why in failed)
            )

    # ---- Transport ----

    @property
    def n_modules(self) -> int:
        return len(self.uris)

    @property
    def supports_broadcast(self) -> bool:
        """Every module is on a channel that broadcasts."""
        return all(c.broadcast for c in self.channels)

    def now_us(self) -> int:
        return host_clock_us()

    def send(self, module: int, packet: bytes) -> None:
        if not 0 <= module < self.n_modules:
            raise IndexError(f"module {module} outside 0..{self.n_modules - 1}")
        q = self._radio_queue(module)
        if q is None:
            self.cfs[module].appchannel.send_packet(packet)
            return
        self._pay(module, q)
        if not self._put(module, q, packet):
            self.dropped[module] += 1
            if packet[1:2] == bytes([Emergency.TYPE]):  # (byte 0: the version) fire and forget, never retried
                self._owed[module] = packet

    def _pay(self, module: int, q: queue.Queue[object]) -> None:
        """An EMERGENCY dropped earlier goes into the link's queue the moment it has room (never waits): the
        commander does not retry one, and cflib's blocking put used to deliver it once the link was back."""
        owed = self._owed.get(module)
        if owed is not None and not q.full() and self._put(module, q, owed, wait_s=0.0):
            del self._owed[module]

    def _radio_queue(self, module: int) -> queue.Queue[object] | None:
        """cflib's one-packet queue of the module's radio link (RadioDriver.out_queue); None for other links."""
        from cflib.crtp.radiodriver import RadioDriver

        link = self.cfs[module].link
        q = getattr(link, "out_queue", None) if isinstance(link, RadioDriver) else None
        return q if isinstance(q, queue.Queue) else None

    def _put(self, module: int, q: queue.Queue[object], data: bytes, wait_s: float = STALL_S) -> bool:
        """The app-channel packet into the link's queue as Crazyflie.send_packet would (appchannel.send_packet's
        packet; packet_sent called), without ever blocking past STALL_S: put_nowait, retried, where cflib's
        RadioDriver.send_packet waits up to 2 s. Returns False (dropped) when the queue stayed full, and at once
        while the module is stalled (_stalled): its queue is still full and nothing was put since (as _room)."""
        import cflib.crazyflie.platformservice as platformservice
        from cflib.crtp.crtpstack import CRTPPacket, CRTPPort

        if self._stalled.get(module) == q.unfinished_tasks and q.full():  # its link has taken nothing since
            return False
        pk = CRTPPacket()
        pk.port, pk.channel, pk.data = CRTPPort.PLATFORM, platformservice.APP_CHANNEL, data
        deadline = time.monotonic() + wait_s
        while True:
            try:
                q.put_nowait(pk)
            except queue.Full:
                if time.monotonic() >= deadline:
                    self._stalled[module] = q.unfinished_tasks
                    return False
                time.sleep(0.0005)
                continue
            self._stalled.pop(module, None)
            self.cfs[module].packet_sent.call(pk)
            return True

    def _room(self, module: int) -> bool:
        """For cflib's own requests (arming): the module's radio link's queue is empty, or empties within
        STALL_S; at once False while the module is stalled, that is until its link takes a packet. The queue
        counts every put that found room (queue.Queue's unfinished_tasks: cflib never calls task_done), and
        room is made only by the link taking one: a count that moved means the module answered, even if
        another sender (cflib's ping) filled the slot again. Best effort: another sender can fill the slot
        between this check and cflib's put (then that put waits for the link, up to cflib's 2 s)."""
        q = self._radio_queue(module)
        if q is None or not q.full():
            self._stalled.pop(module, None)
            return True
        if self._stalled.get(module) == q.unfinished_tasks:
            return False
        deadline = time.monotonic() + STALL_S
        while q.full():
            if time.monotonic() >= deadline:
                self._stalled[module] = q.unfinished_tasks
                return False
            time.sleep(0.0005)
        self._stalled.pop(module, None)
        return True

    def broadcast(self, packet: bytes) -> None:
        """To every module: one broadcast per channel that has one, unicast on the others."""
        for k in range(len(self.channels)):
            self.broadcast_on(k, packet)

    def broadcast_on(self, channel: int, packet: bytes) -> None:
        b = self._broadcasters[channel]
        if b is None:
            for i in self.channels[channel].modules:
                self.send(i, packet)
        else:
            b.send(packet)

    def broadcast_stamped(self, channel: int, packet: bytes, stamp_at: int) -> None:
        """A broadcast whose u64 host time at byte stamp_at (a beacon's, a sync request's) is stamped as it goes
        to the radio; unicast (stamped as each leaves) where the channel does not broadcast."""
        b = self._broadcasters[channel]
        if b is None:
            for i in self.channels[channel].modules:
                self.send(i, stamp(packet, stamp_at, self.now_us()))
        else:
            b.send_stamped(packet, stamp_at)

    def receive(self, timeout_s: float) -> list[tuple[int, bytes]]:
        for module in list(self._owed):
            q = self._radio_queue(module)
            if q is None:
                del self._owed[module]
            else:
                self._pay(module, q)
        out = []
        try:
            out.append(self._rx.get(timeout=max(0.0, timeout_s)) if timeout_s > 0 else self._rx.get_nowait())
        except queue.Empty:
            return out
        while True:
            try:
                out.append(self._rx.get_nowait())
            except queue.Empty:
                return out

    # ---- parameters ----

    def has_param(self, module: int, name: str) -> bool:
        toc = self.cfs[module].param.toc
        group, _, short = name.partition(".")
        return toc is not None and short in toc.toc.get(group, {})  # (cflib's lookup by name prints a miss)

    def set_param(self, module: int, name: str, value: float, timeout_s: float = 2.0) -> float:
        """Write a parameter, then read it back from the module; returns the value in effect.

        Raises ParamError when the module lacks the parameter, does not answer, or kept another value
        (the app's callback refused the write)."""
        import struct

        who = self._require_param(module, name)
        element = self.cfs[module].param.toc.get_element_by_complete_name(name)
        self._param_exchange(module, name, value, timeout_s)  # answered by the echo of the written value
        kept = float(self._param_exchange(module, name, None, timeout_s, "read-back"))  # what is in effect
        if element.ctype == "float":
            wanted = struct.unpack("<f", struct.pack("<f", float(value)))[0]  # as the board stores it
        else:
            wanted = float(int(value))
        if kept != wanted:
            raise ParamError(f"{who}: {name} = {value:g} was refused; the module keeps {kept:g}")
        return kept

    def get_param(self, module: int, name: str, timeout_s: float = 2.0) -> float:
        """Read a parameter from the module (not cflib's cached value); raises ParamError."""
        self._require_param(module, name)
        return float(self._param_exchange(module, name, None, timeout_s))

    def write_param(self, module: int, name: str, value: float, timeout_s: float = 2.0) -> None:
        """Write a parameter and wait for the module's echo, without a read-back: for a command the firmware
        takes and clears at once (health.startPropTest); raises ParamError."""
        self._require_param(module, name)
        self._param_exchange(module, name, value, timeout_s)

    def _who(self, module: int) -> str:
        """The module as messages name it."""
        return f"{self.names[module]} ({self.uris[module]})"

    def _require_param(self, module: int, name: str) -> str:
        """The module's name for messages; ParamError if it has no such parameter."""
        who = self._who(module)
        if not self.has_param(module, name):
            raise ParamError(f"{who}: no parameter {name}")
        return who

    def _param_exchange(self, module: int, name: str, value: float | None, timeout_s: float, what: str = "") -> str:
        """Write value (None: request a read) and return what the module answers (what: the request, as the
        ParamError names it when none comes)."""
        cf = self.cfs[module]
        group, _, short = name.partition(".")
        seen: list[str] = []
        got = threading.Condition()

        def on_update(_name: str, v: str) -> None:
            with got:
                seen.append(v)
                got.notify_all()

        cf.param.add_update_callback(group=group, name=short, cb=on_update)
        try:
            if value is None:
                cf.param.request_param_update(name)
            else:
                cf.param.set_value(name, value)
            with got:
                if not got.wait_for(lambda: len(seen) >= 1, timeout_s):
                    what = what or ("read" if value is None else "write")
                    raise ParamError(f"{self._who(module)}: no answer to the {what} of {name}")
        finally:
            cf.param.remove_update_callback(group=group, name=short, cb=on_update)
        return seen[0]

    # ---- logs ----

    def has_log(self, module: int, name: str) -> bool:
        toc = self.cfs[module].log.toc
        group, _, short = name.partition(".")
        return toc is not None and short in toc.toc.get(group, {})

    def read_log(self, module: int, names: Sequence[str], timeout_s: float = 2.0) -> dict[str, float]:
        """A sample of these log variables (at most 26 bytes of them: one log packet) that arrived after this call; raises
        ParamError. The log block is made once per module and set of names and streams on (every 50 ms) until
        end_log_reads: one made and deleted per read ran cflib's block ids round (they wrap at 255) onto blocks in
        use (the battery's)."""
        from cflib.crazyflie.log import LogConfig

        who = self._who(module)
        key = (module, tuple(names))
        entry = self._log_reads.get(key)
        if entry is None:
            toc = self.cfs[module].log.toc
            conf = LogConfig(name=f"hmq_read{len(self._log_reads)}", period_in_ms=50)
            for n in names:
                if not self.has_log(module, n):
                    raise ParamError(f"{who}: no log variable {n}")
                group, _, short = n.partition(".")
                conf.add_variable(n, toc.toc[group][short].ctype)
            entry = _LogRead(conf)
            conf.data_received_cb.add_callback(entry.take)
            try:
                self.cfs[module].log.add_config(conf)
                conf.start()
            except (KeyError, AttributeError) as e:
                raise ParamError(f"{who}: cannot log {', '.join(names)}: {e}") from None
            self._log_reads[key] = entry
        return entry.after(time.monotonic(), timeout_s, f"{who}: no log packet of {', '.join(names)} within {timeout_s:g} s")

    def end_log_reads(self, module: int) -> None:
        """Delete the module's log blocks of read_log (a dead link: they went with it)."""
        for key in [k for k in self._log_reads if k[0] == module]:
            try:
                self._log_reads.pop(key).conf.delete()
            except Exception:  # noqa: BLE001 - a dead link
                pass

    # ---- links and platform ----

    def lost_links(self) -> dict[int, str]:
        """Modules whose link dropped, with cflib's reason."""
        return dict(self._lost)

    def platform_arm(self, armed: bool = True) -> None:
        """The firmware's own arming (the Bolt needs it before its motors spin)."""
        for i, cf in enumerate(self.cfs):
            if cf.link is not None and self._room(i):
                cf.supervisor.send_arming_request(armed)
                self._platform_armed[i] = armed

    def close(self) -> None:
        """Disarm every module's platform, then close every link. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        deadline = time.monotonic() + OWED_WAIT_S
        while self._owed and time.monotonic() < deadline:  # an EMERGENCY still owed: its link may be back
            self.receive(0.0)
            time.sleep(0.005)
        for i, cf in enumerate(self.cfs):
            try:
                if cf.link is not None and self._room(i):  # a module that stopped answering does not delay the others'
                    cf.supervisor.send_arming_request(False)
                    self._platform_armed[i] = False
            except Exception:  # a dead link: nothing more to send on it
                pass
        time.sleep(0.05)  # let the disarm requests leave before the links close
        for cf in self.cfs:
            try:
                cf.close_link()
            except Exception:
                pass
        for b in self._broadcasters:
            if b is not None:
                b.close()
