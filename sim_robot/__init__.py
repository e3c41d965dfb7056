"""Simulated Nomad 200 over UDP (later issues)."""
