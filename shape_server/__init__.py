"""shape_server: publishes the formation's time-varying parameters."""
