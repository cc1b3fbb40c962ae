"""gpsexp: guided policy search under unknown dynamics (Levine & Abbeel, NIPS 2014)."""

__version__ = "0.1.0"
