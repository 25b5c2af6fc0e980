"""The error budget of an f32 evaluation, the same rule as crates/occ-model/src/tolerance.rs.

An n-term f32 sum in any order errs by at most gamma(n) * sum|terms|, gamma(n) = n u / (1 - n u),
u = 2^-24 (Higham, Accuracy and Stability of Numerical Algorithms, 2nd ed., 3.1). To first order
the relative errors of the layers add up: each weight tensor contributes gamma of its reduction
length (conv [out, in/groups, k..]: in/groups * k^d; torch Linear [out, in]: in), each rank-1
tensor two roundings, and reductions without weights are added by name. Two f32 evaluations that
each meet the budget differ by at most twice it, whatever CPU or GPU summed them; errors are
measured norm-wise (max |a - b| / max |reference|).
"""

U = 2.0 ** -24


def gamma(n):
    nu = max(int(n), 1) * U
    assert nu < 0.5, f'gamma({n}): reduction too long for a first-order bound'
    return nu / (1.0 - nu)


def module_budget(module):
    """Relative budget of every float parameter and buffer of a torch module (the Rust rule:
    burn keeps running statistics as module state too, so both count)."""
    total = 0.0
    tensors = list(module.parameters()) + [b for b in module.buffers() if b.is_floating_point()]
    for t in tensors:
        if t.dim() <= 1:
            total += 2 * U
        elif t.dim() == 2:
            total += gamma(t.shape[1])  # torch Linear weights are [out, in]
        else:
            n = 1
            for s in t.shape[1:]:
                n *= s
            total += gamma(n)
    return total


def between_two_paths(budget):
    return 2.0 * budget
