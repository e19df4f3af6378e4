"""OpenCL sources of ssr-cl, shipped as package data (see ssr_cl.kernels loader)."""
