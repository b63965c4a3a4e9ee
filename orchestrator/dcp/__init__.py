"""The Distributed Co-Simulation Protocol (DCP 1.0, Modelica Association) on the master's side:
remote units reached over UDP/IPv4, never through FMI.

pdu.py          the PDUs as bytes and back (little endian, DCP 1.0 sec. 5)
description.py  the slave description (dcpSlaveDescription XML) read as the variables the
                master's checks use
link.py         the master's UDP socket: control requests with bounded, retried waits and
                the DAT_input_output exchange
remote.py       `RemoteInstance`: a DCP slave driven through the master state machine in
                soft real time, stepped by the co-simulation master like an FMU instance
"""
