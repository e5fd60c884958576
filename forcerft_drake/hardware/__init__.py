"""Device drivers for the real station (imported lazily: none is needed in simulation)."""
