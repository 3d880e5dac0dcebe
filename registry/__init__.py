"""Dataset registry: catalogue of recipes, builders, and the HDF5/MCAP store."""
