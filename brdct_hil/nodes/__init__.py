"""Node layer: what runs a bus node process (realtime set-up; the node base follows)."""
