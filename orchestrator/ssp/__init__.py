"""SSP 1.0 archives: read as scenario tables (reader.py, below orchestrator.spec, which reads
a scenario's `system`), a scenario written as one (writer.py, `usv-cosim export`, above
orchestrator.bind), and what both say alike (format.py: names, namespaces, value types and
their text, the annotations). Nothing is imported here: the reader and the writer sit in
different layers (docs/design.md, "Imports run one way")."""
