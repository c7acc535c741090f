"""Planner service: chess move + board -> pick/place actions -> jerk-limited arm trajectory."""
