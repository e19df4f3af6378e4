"""Package data: the default SSR cost model (ssr_cost_model.json, read by ssr_cl.adapt)."""
