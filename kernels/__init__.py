"""OpenCL C sources of stmcl, shipped as package data (one file per computation)."""
