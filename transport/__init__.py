"""Transport: how the loop reaches watchers and other processes (Zenoh, the Foxglove live server)."""
