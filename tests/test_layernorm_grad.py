"""agent.oracles' LayerNorm gradients, the bench's yardstick: the fp64 reference and exact variants agree
with fp32 torch."""

import torch

from agent.oracles import exact_affine, make_case, native, reference, rel_error, upcast


def test_reference_matches_torchs_fp32_kernel():
    case = make_case(64, 32, torch.float32, seed=1)
    for got, ref in zip(native(*case), reference(*case), strict=True):
        assert rel_error(got, ref) < 1e-5


def test_exact_variants_sum_bf16_gradients_to_fp32_precision():
    case = make_case(1000, 64, torch.bfloat16, seed=2)
    ref = reference(*case)
    for variant in (exact_affine, upcast):
        dx, dgamma, dbeta = variant(*case)
        assert dx.dtype == torch.bfloat16 and dgamma.dtype == dbeta.dtype == torch.float32
        assert rel_error(dx, ref[0]) < 1e-2  # bf16 rounding of the result
        assert rel_error(dgamma, ref[1]) < 1e-5 and rel_error(dbeta, ref[2]) < 1e-5
