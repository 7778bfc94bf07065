import torch


def random_dmp_inputs(b, d, n, dtype=torch.float64, seed=0, weight_scale=50.0):
    gen = torch.Generator().manual_seed(seed)
    w = torch.randn(b, d, n, generator=gen, dtype=dtype) * weight_scale
    g = torch.randn(b, d, generator=gen, dtype=dtype)
    y0 = torch.randn(b, d, generator=gen, dtype=dtype)
    dy0 = torch.randn(b, d, generator=gen, dtype=dtype)
    return w, g, y0, dy0
