"""The pilot model (:mod:`harness.pilot.model`) and the demonstration-log generator (:mod:`harness.pilot.demos`)."""
