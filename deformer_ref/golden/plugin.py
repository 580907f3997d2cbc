"""pytest plugin (entry point pytest11): inactive unless --deformer-backend is given."""
