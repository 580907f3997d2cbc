"""return_intermediate stacking the raw layer outputs (only the last one normalised)."""

import numpy as np

from deformer_ref import transformer
from deformer_ref.nn import layer_norm, scope

from ._base import mutate


def decoder(tgt, memory, params, num_layers, num_heads, *, return_intermediate=False, **kw):
    if not return_intermediate:
        return transformer.decoder(tgt, memory, params, num_layers, num_heads, **kw)
    out, stack = tgt, []
    for i in range(num_layers):
        out = transformer.decoder_layer(out, memory, scope(params, f"layers.{i}"), num_heads, **kw)
        stack.append(out)
    stack[-1] = layer_norm(out, params["norm.weight"], params["norm.bias"])
    return np.stack(stack)


BACKEND = mutate(**{"transformer.decoder": decoder})
