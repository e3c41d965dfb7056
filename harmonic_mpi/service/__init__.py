"""The planner service: ``harmonic-planner``, a ZeroMQ ROUTER server that keeps the
anytime field iterating and answers requests between sweeps (docs/service.md).

- ``protocol``: the msgpack messages, their validation and the error reasons;
- ``state``: what the clients told it (map overlay, goals, robot) in cells;
- ``engine``: the iterating core (``FieldEngine``: ``step``/``vector``/``update_map``);
- ``server``: ``Service`` (the requests) and the socket loop (the command line is
  ``harmonic_mpi.cli.serve``);
- ``client``: ``PlannerClient``, a DEALER client with Lazy Pirate retries.
"""
