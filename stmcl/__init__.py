"""stmcl: snap-together motion graphs from motion capture, with OpenCL distance kernels."""

__version__ = "0.1.0"
