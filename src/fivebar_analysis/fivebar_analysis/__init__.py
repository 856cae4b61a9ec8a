"""Offline analysis: step metrics, offline closed loop, gain study."""
