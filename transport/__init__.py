"""Transport: how the loop reaches watchers and other processes (Zenoh, the registry of the loops running on
this laptop, the Foxglove live server)."""
