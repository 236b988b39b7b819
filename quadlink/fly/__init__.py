"""The fly loop: vehicle sessions, tick scheduling, the outer loops, failsafes and logging."""
