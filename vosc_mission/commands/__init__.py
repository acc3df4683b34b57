"""The command layer: the bodies of the `vosc` commands (`vosc_mission.cli` parses).

The only modules, with `vosc_mission.cli`, that write to the terminal: each body turns
the library's results and exceptions into lines on stdout / stderr and an `ExitCode`.
"""
