# No disturbance: d(t) = 0 (physics checks, sanity runs).
name: none
kind: none
