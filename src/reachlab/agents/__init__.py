"""Learners for UR5 Reacher: off-the-shelf algorithms with the study's settings."""
