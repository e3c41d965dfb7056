"""TR+ controller, map database, global planner, ZeroMQ client (later issues)."""
