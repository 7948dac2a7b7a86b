"""Create 2 Open Interface: specification tables and a sans-I/O codec."""
