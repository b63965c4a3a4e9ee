"""The co-simulation at run time: the master, its algorithms, its hooks (manipulators, observers), links, events,
pacing, recorder."""
