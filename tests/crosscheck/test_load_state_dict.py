"""deformer_ref.adapters.torch.load_state_dict and to_torch (spec/porting.md PORT-2, PORT-4): every
check runs before the module is touched, a refusal leaves it as it was, values arrive bit-exact."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from torch import nn

from deformer_ref.adapters import torch as A
from tests.hostile import BadStr, Raises


def _snapshot(module):
    return {k: (v.dtype, v.detach().clone()) for k, v in module.state_dict().items()}


def _same(module, snap):
    now = module.state_dict()
    return now.keys() == snap.keys() and all(now[k].dtype == d and torch.equal(now[k], v) for k, (d, v) in snap.items())


class Net(nn.Module):  # float32 whatever torch's default dtype (other test modules change it)
    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(3, 2, dtype=torch.float32)
        self.bn = nn.BatchNorm1d(2, dtype=torch.float32)


def _state(net, **over):
    out = {k: v.detach().double().numpy() if v.is_floating_point() else v.numpy() for k, v in net.state_dict().items()}
    out.update(over)
    return out


class Stubborn(nn.Module):  # keeps its float32 parameter whatever .to() asks
    def __init__(self):
        super().__init__()
        self.weight = nn.Parameter(torch.full((2, 3), 0.5, dtype=torch.float32))

    def _apply(self, fn, recurse=True):
        return self


class Mixed(nn.Module):  # a Linear that converts and a child that does not
    def __init__(self):
        super().__init__()
        self.lin, self.stub = nn.Linear(3, 2, dtype=torch.float32), Stubborn()


def test_a_refusal_leaves_the_module_untouched():  # PORT-4
    net = Net()
    snap = _snapshot(net)
    for bad in (
        {"lin.weight": np.zeros((3, 3))},  # mis-shaped
        {"lin.nope": np.zeros(2)},  # unexpected
        {"bn.num_batches_tracked": np.array(2.7)},  # does not fit the int buffer
        {"lin.weight": np.zeros((2, 3), complex)},  # not a real number
    ):
        with pytest.raises((ValueError, TypeError)):
            A.load_state_dict(net, _state(net, **bad), torch.float64)
        assert _same(net, snap), bad  # still float32, still its own values
    mixed = Mixed()
    snap = _snapshot(mixed)
    state = {k: np.full(tuple(v.shape), 0.25) for k, v in mixed.state_dict().items()}
    with pytest.raises(ValueError, match=r"stub.weight \(torch.float32\)"):
        A.load_state_dict(mixed, state, torch.float64)  # refused after .to(): undone
    assert _same(mixed, snap) and mixed.lin.weight.dtype == torch.float32
    A.load_state_dict(net, _state(net), torch.float64)
    assert net.lin.weight.dtype == torch.float64 and net.bn.num_batches_tracked.dtype == torch.int64


def test_nan_and_signed_zero_arrive_bit_exact_and_are_not_called_rounded():  # PORT-4
    w = np.zeros((2, 3))
    w.flat[:4] = [np.nan, -0.0, np.inf, 5e-324]
    w.view(np.uint64).flat[4] = 0x7FF8_0000_DEAD_BEEF  # a NaN with a payload
    lin = A.load_state_dict(nn.Linear(3, 2), {"weight": w, "bias": np.zeros(2)}, torch.float64)
    assert np.array_equal(lin.weight.detach().numpy().view(np.uint64), w.view(np.uint64))


@pytest.mark.parametrize("bad", [object(), None, {"weight": np.zeros(2)}, nn.Linear])
def test_a_non_module_is_a_type_error_naming_module(bad):  # PORT-4
    with pytest.raises(TypeError, match=r"^module: expected a torch.nn.Module"):
        A.load_state_dict(bad, {}, torch.float64)


def test_big_endian_arrays_are_converted_exactly():  # PORT-2, PORT-4
    w = np.random.default_rng(0).normal(size=(2, 3))
    t = A.to_torch(w.astype(">f8"), torch.float64)
    assert np.array_equal(t.numpy(), w)
    assert np.array_equal(A.to_torch(w.astype(">f4"), torch.float32).numpy(), w.astype(np.float32))
    net = Net()
    state = {k: v.astype(v.dtype.newbyteorder(">")) for k, v in _state(net, **{"lin.weight": w}).items()}
    A.load_state_dict(net, state, torch.float64)
    assert np.array_equal(net.lin.weight.detach().numpy(), w)
    assert int(net.bn.num_batches_tracked) == int(state["bn.num_batches_tracked"])


@pytest.mark.parametrize(
    "value",
    [np.array(2.7), np.array(np.nan), np.array(np.inf), np.array(2.0**63), np.uint64(2**63 + 5), 2**64, -(2**70)],
)
def test_an_integer_buffer_refuses_what_does_not_fit(value):  # PORT-4
    net = Net()
    with pytest.raises((ValueError, TypeError), match=r"^state\['bn.num_batches_tracked'\]: "):
        A.load_state_dict(net, _state(net, **{"bn.num_batches_tracked": value}), torch.float64)
    assert int(net.bn.num_batches_tracked) == 0


@pytest.mark.parametrize("value", [np.array(3.0), 3, np.int32(3), np.uint64(3), torch.tensor(3, dtype=torch.int16)])
def test_an_integer_buffer_takes_exact_integers(value):  # PORT-4
    net = Net()
    A.load_state_dict(net, _state(net, **{"bn.num_batches_tracked": value}), torch.float64)
    assert net.bn.num_batches_tracked.dtype == torch.int64 and int(net.bn.num_batches_tracked) == 3


@pytest.mark.parametrize(
    ("state", "match"),
    [
        ([("lin.weight", np.zeros((2, 3)))], r"^state: expected a mapping"),
        ({BadStr(): np.zeros(2)}, r"^state: names must be strings, got a key of type BadStr"),
        ({"lin.bias": Raises(SystemExit(3), (2,))}, r"^state\['lin.bias'\]: .*SystemExit: 3"),
        ({"lin.bias": torch.zeros(2, dtype=torch.complex64)}, r"^state\['lin.bias'\]: "),
    ],
)
def test_hostile_state_gives_named_errors(state, match):  # PORT-4, INPUT-15
    net = Net()
    snap = _snapshot(net)
    with pytest.raises(TypeError, match=match):
        A.load_state_dict(net, state, torch.float64, allow_missing=("lin.", "bn."))
    assert _same(net, snap)


def test_allow_missing_is_a_tuple_of_prefixes():  # PORT-4: a bare string would allow every name
    with pytest.raises(TypeError, match=r"^allow_missing: "):
        A.load_state_dict(Net(), {}, torch.float64, allow_missing="lin.")
    net = A.load_state_dict(
        Net(), {"lin.weight": np.ones((2, 3)), "lin.bias": np.ones(2)}, torch.float64, allow_missing=("bn.",)
    )
    assert net.bn.weight.dtype == torch.float64


def test_low_precision_tensors_load_exactly():  # PORT-2, PORT-4
    w = torch.randn(2, 3).to(torch.bfloat16)
    lin = A.load_state_dict(nn.Linear(3, 2), {"weight": w, "bias": torch.zeros(2)}, torch.float64)
    assert torch.equal(lin.weight.detach(), w.double())


@pytest.mark.parametrize(
    ("value", "dtype"),
    [(1e300, torch.float32), (1e39, torch.bfloat16), (7e4, torch.float16), (2.0**128, torch.float32)],
)
def test_a_finite_value_that_overflows_the_dtype_is_refused_by_key(value, dtype):
    """PORT-4: a finite value beyond the dtype's largest (finfo.max) would load as inf: refused,
    naming the key, and the module is left as it was. inf itself stays inf (it is not rounding)."""
    assert value > torch.finfo(dtype).max
    m = nn.Linear(3, 2, dtype=torch.float32)
    snap = _snapshot(m)
    w = np.zeros((2, 3))
    w[1, 2] = value
    with pytest.raises(ValueError, match=r"state\['weight'\].*overflow"):
        A.load_state_dict(m, {"weight": w, "bias": np.zeros(2)}, dtype)
    assert _same(m, snap)
    w[1, 2] = np.inf
    A.load_state_dict(m, {"weight": w, "bias": np.zeros(2)}, dtype)
    assert torch.isinf(m.weight[1, 2]) and m.weight.dtype == dtype
