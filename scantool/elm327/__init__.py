"""A virtual ELM327 in front of the CAN bus, for the OBD apps and libraries that speak its
AT-command protocol (python-OBD, Torque, Car Scanner, pyobd).

- :mod:`scantool.elm327.interpreter`: the chip's command set and formatting, pure (lines in,
  text out, the OBD request sent through an injected callable).
- :mod:`scantool.elm327.frames`: ISO-TP frames of an answer as the chip prints them.
- :mod:`scantool.elm327.bus_sender`: that callable on a real bus, through the scan tool's
  ISO-TP client (:class:`scantool.client.ObdClient`).
- :mod:`scantool.elm327.serve`: the pseudo-terminal and the TCP port; the command is
  :mod:`scantool.commands.elm327`.
"""
