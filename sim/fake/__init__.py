"""The fake autopilot: a MAVLink 2 endpoint that behaves like ArduCopter, ArduPlane or PX4.

A pure core and a thin shell around it (docs/fake-autopilot.md):

* :mod:`sim.fake.wire` -- the fake's own MAVLink numbers (results, mode flags, type-mask bits, message
  ids) and :class:`~sim.fake.wire.Outgoing`, one message to send on one link;
* :mod:`sim.fake.convert` -- the fake's own conversions of message fields (scalings, signs, headings);
* :mod:`sim.fake.firmware` -- one module per firmware (``arducopter``, ``arduplane``, ``px4``) on a
  common base (:mod:`sim.fake.firmware.base`): identity, modes, commands, setpoints;
* :mod:`sim.fake.telemetry` -- message streams per link and the messages that report the vehicle;
* :mod:`sim.fake.params` -- the parameter protocol;
* :mod:`sim.fake.target` -- the target published as system 2, and an external target taken as truth;
* :mod:`sim.fake.target_codec` -- target messages encoded and decoded (shared with the target emitter);
* :mod:`sim.fake.truth` -- ground truth: ``truth.csv`` and the metrics of the report;
* :mod:`sim.fake.core` -- :class:`~sim.fake.core.AutopilotCore`: decoded messages in, messages out,
  simulated time stepped explicitly; no socket, no clock;
* :mod:`sim.fake.memory` -- :class:`~sim.fake.memory.InProcessFake`: the core with in-memory links;
* :mod:`sim.fake.links` -- :class:`~sim.fake.links.Link`: one endpoint (tcpin, udpin, udpout) on
  :mod:`companion.mavlink.transport`;
* :mod:`sim.fake.server` -- :class:`~sim.fake.server.FakeAutopilot`: the links, pacing, lockstep,
  recording, signals.
"""

import os

os.environ.setdefault("MAVLINK20", "1")  # before any module of the package imports pymavlink
