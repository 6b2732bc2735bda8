"""Scripted team policies for darrms-env: DARRMS and its baselines."""
