"""Campaigns shipped with TwinLift (``groundstation campaign robustness``)."""
