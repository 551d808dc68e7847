# quickstart.py: one run, then a batch of 64 gains in one compiled call.
import numpy as np

import funnel_jax as fj

cfg = fj.RunConfig(controller="lookahead", tf=60.0, log_interval=0.1)  # static: a change recompiles
res = fj.simulate(fj.Params(), cfg)                                     # one run, Tables 1-2 defaults
print(float(res.metrics["max_ratio"]), res.log.out.xi.shape)            # max |ξ|/ν; (601, 2) logged ξ

k1 = np.stack([np.linspace(2, 12, 64)] * 2, axis=-1)                    # (64, 2): a leading axis is a batch
out = fj.simulate_batch(fj.Params(controller=fj.ControllerParams(k1=k1)), cfg)
print(np.asarray(out.metrics["conv_time"]).shape)                       # (64,): one value per run
