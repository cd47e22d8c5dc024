"""Maximum-likelihood normal fit of a sample with right-censored entries.

Conventions (every function here):
  * A sample is two 1-D arrays: exact observations ``observed`` (N,) and
    upper bounds ``bounds`` (C,) of the censored entries (each censored value
    is known only to lie below its bound), each with a bool mask of the
    entries that count (padding = False), so one compiled function serves
    samples of any size up to N and C.
  * The model is i.i.d. normal ``N(mu, sd^2)``; the likelihood is
    ``prod phi((h - mu) / sd) / sd * prod Phi((c - mu) / sd)`` (Tobit model
    with right censoring). The maximum is found by expectation-maximisation,
    a fixed number of iterations (``lax.fori_loop``), which increases the
    likelihood at every step.
  * Results are NaN when no observation counts.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.special import log_ndtr

#: log(sqrt(2 pi)), the normal log-density's constant.
_LOG_SQRT_2PI = 0.9189385332046727


def _inverse_mills(alpha: jnp.ndarray) -> jnp.ndarray:
    """phi(alpha) / Phi(alpha), computed in log space (stable for alpha << 0)."""
    return jnp.exp(-0.5 * alpha * alpha - _LOG_SQRT_2PI - log_ndtr(alpha))


def censored_normal_mle(observed: jnp.ndarray, observed_mask: jnp.ndarray,
                        bounds: jnp.ndarray, bounds_mask: jnp.ndarray, *,
                        iterations: int = 300,
                        sd_floor: float = 1e-6) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Mean and standard deviation of a normal sample with right-censored entries (EM).

    E-step: each censored entry with bound ``c`` is replaced by the moments of
    the normal truncated above at ``c``: with ``a = (c - mu) / sd`` and
    ``l = phi(a) / Phi(a)``, ``E[h] = mu - sd l`` and
    ``E[h^2] = mu^2 + sd^2 - sd l (mu + c)``. M-step: ``mu`` and ``sd^2`` are
    the mean and variance of the completed sample. Starts from the mean and
    s.d. of the exact observations.

    Args:
      observed: (N,) float exact observations.
      observed_mask: (N,) bool, which observations count.
      bounds: (C,) float upper bounds of the censored entries (non-finite
        bounds must be masked out).
      bounds_mask: (C,) bool, which censored entries count.
      iterations: EM iterations (static).
      sd_floor: smallest standard deviation (same units as the data); keeps
        a sample of equal observations well defined.

    Returns:
      (mu (), sd ()) of the observations' float dtype; NaN when no observation counts.

    References:
      Tobin, "Estimation of relationships for limited dependent variables",
      Econometrica 26 (1958); Dempster, Laird & Rubin, "Maximum likelihood from
      incomplete data via the EM algorithm", JRSS B 39 (1977).
    """
    h = jnp.asarray(observed)
    dt = h.dtype
    om = jnp.asarray(observed_mask, bool)
    c = jnp.asarray(bounds, dt)
    cm = jnp.asarray(bounds_mask, bool)
    no = jnp.sum(om).astype(dt)
    n = no + jnp.sum(cm).astype(dt)
    # centred on the observations' mean (the fit is shift-equivariant; keeps
    # the second moments free of cancellation in float32)
    ref = jnp.sum(jnp.where(om, h, 0.0)) / jnp.maximum(no, 1.0)
    hz = jnp.where(om, h - ref, 0.0)
    cz = jnp.where(cm, c - ref, 0.0)
    s1 = jnp.sum(hz)
    s2 = jnp.sum(hz * hz)
    mu0 = s1 / jnp.maximum(no, 1.0)
    var0 = s2 / jnp.maximum(no, 1.0) - mu0 * mu0
    floor = jnp.asarray(sd_floor, dt)
    sd0 = jnp.sqrt(jnp.maximum(var0, floor * floor))

    def step(_, carry):
        mu, sd = carry
        lam = _inverse_mills((cz - mu) / sd)
        m1 = mu - sd * lam
        m2 = mu * mu + sd * sd - sd * lam * (mu + cz)
        t1 = s1 + jnp.sum(jnp.where(cm, m1, 0.0))
        t2 = s2 + jnp.sum(jnp.where(cm, m2, 0.0))
        mu_n = t1 / n
        var = t2 / n - mu_n * mu_n
        return mu_n, jnp.sqrt(jnp.maximum(var, floor * floor))

    mu, sd = jax.lax.fori_loop(0, int(iterations), step, (mu0, sd0))
    ok = no > 0
    nan = jnp.asarray(jnp.nan, dt)
    return jnp.where(ok, mu + ref, nan), jnp.where(ok, sd, nan)
