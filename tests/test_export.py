"""The CasADi export reproduces the torch model, and its derivatives are what each mode claims."""

from __future__ import annotations

import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
import torch

from snocp.control.ocp import MultipleShootingOCP, OCPSpec
from snocp.model import export, train


def _points(problem, n=20, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-2, 2, (n, problem.nx)), rng.uniform(-1.5, 1.5, (n, problem.nu))


def test_export_equals_torch(small_arm):
    problem, art, _ = small_arm
    model = train.build_model(art.checkpoint)
    X, U = _points(problem)
    with torch.no_grad():
        ref = model(torch.from_numpy(X), torch.from_numpy(U)).numpy()
        A_ref, B_ref = (t.numpy() for t in model.AB(torch.from_numpy(X), torch.from_numpy(U)))
    AB = export.load_function(art.export_dir / "AB.casadi")
    for mode in ("structured", "autodiff", "fd"):
        f = export.load_function(art.export_dir / export.FUNCTION_FILES[mode])
        out = np.array([np.array(f(x, u)).ravel() for x, u in zip(X, U)])
        assert np.max(np.abs(out - ref)) < 1e-6, mode
    for i, (x, u) in enumerate(zip(X, U)):
        A, B = AB(x, u)
        assert A.shape == (problem.nx, problem.nx) and B.shape == (problem.nx, problem.nu)
        assert np.max(np.abs(np.array(A) - A_ref[i])) < 1e-6
        assert np.max(np.abs(np.array(B) - B_ref[i])) < 1e-6


def _jacobians(f):
    x, u = ca.MX.sym("x", f.size1_in(0)), ca.MX.sym("u", f.size1_in(1))
    y = f(x, u)
    return ca.Function("J", [x, u], [ca.jacobian(y, x), ca.jacobian(y, u)])


def test_structured_jacobian_is_A_B_and_autodiff_is_not(small_arm):
    problem, art, _ = small_arm
    AB = export.load_function(art.export_dir / "AB.casadi")
    J_s = _jacobians(export.load_function(art.export_dir / "dynamics_structured.casadi"))
    J_a = _jacobians(export.load_function(art.export_dir / "dynamics_autodiff.casadi"))
    J_fd = _jacobians(export.load_function(art.export_dir / "dynamics_fd.casadi"))
    X, U = _points(problem)
    gap = []
    for x, u in zip(X, U):
        A, B = (np.array(m) for m in AB(x, u))
        Jx, Ju = (np.array(m) for m in J_s(x, u))
        assert np.max(np.abs(Jx - A)) < 1e-9 and np.max(np.abs(Ju - B)) < 1e-9
        Ax, Au = (np.array(m) for m in J_a(x, u))
        gap.append(np.max(np.abs(Ax - A)))
        Fx, Fu = (np.array(m) for m in J_fd(x, u))
        assert np.max(np.abs(Fx - Ax)) < 1e-5 and np.max(np.abs(Fu - Au)) < 1e-5  # fd approximates autodiff
        assert np.max(np.abs(Fx - Ax)) > 1e-14  # ... by differencing, not AD
    assert min(gap) > 1e-6, "the autodiff Jacobian must include the dA/dx x terms that A alone lacks"


def test_fd_method_is_the_configured_scheme(small_arm):
    """``ocp.fd_method`` reaches CasADi: central differences are closer to autodiff than forward."""
    problem, art, _ = small_arm
    assert problem.ocp.fd_method == "forward"
    net = export.weights_from_checkpoint(art.checkpoint)
    J_a = _jacobians(export.dynamics_function(net, "autodiff"))
    err = {}
    for method in ("forward", "central"):
        J = _jacobians(export.dynamics_function(net, "fd", method))
        err[method] = np.median(
            [np.max(np.abs(np.array(J(x, u)[0]) - np.array(J_a(x, u)[0]))) for x, u in zip(*_points(problem))]
        )
    assert 0 < err["central"] < err["forward"] < 1e-5, err


def test_solver_sees_A_and_B(small_arm):
    """IPOPT's constraint Jacobian, built from the structured function, has blocks I + dt A and dt B."""
    problem, art, _ = small_arm
    f = export.load_function(art.export_dir / "dynamics_structured.casadi")
    AB = export.load_function(art.export_dir / "AB.casadi")
    nx, nu, N, dt = problem.nx, problem.nu, 3, problem.env.dt
    spec = OCPSpec(
        nx=nx,
        nu=nu,
        horizon=N,
        dt=dt,
        Q=(1,) * nx,
        R=(1,) * nu,
        Q_terminal=(1,) * nx,
        x_lower=(-10,) * nx,
        x_upper=(10,) * nx,
        u_lower=(-1,) * nu,
        u_upper=(1,) * nu,
    )
    ocp = MultipleShootingOCP(spec, f)
    jac_g = ocp.solver.get_function("nlp_jac_g")
    rng = np.random.default_rng(1)
    X, U = rng.uniform(-1, 1, (nx, N + 1)), rng.uniform(-1, 1, (nu, N))
    w = np.concatenate([X.ravel(order="F"), U.ravel(order="F")])
    J = np.array(jac_g(w, np.zeros(nx + (nx + nu) * (N + 1)))[1])  # p: x_init, each node's goal and control reference
    for k in range(N):
        rows = slice(nx * (k + 1), nx * (k + 2))  # gap k: x_{k+1} - x_k - dt f(x_k, u_k)
        A, B = (np.array(m) for m in AB(X[:, k], U[:, k]))
        dX = J[rows, nx * k : nx * (k + 1)]
        dU = J[rows, nx * (N + 1) + nu * k : nx * (N + 1) + nu * (k + 1)]
        assert np.allclose(dX, -(np.eye(nx) + dt * A), atol=1e-9)
        assert np.allclose(dU, -dt * B, atol=1e-9)


def test_exports_load_without_torch(small_arm):
    _, art, _ = small_arm
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "import casadi as ca, numpy as np\n"
        f"f = ca.Function.load({str(art.export_dir / 'dynamics_structured.casadi')!r})\n"
        "print(np.array(f(np.zeros(4), np.ones(2))).ravel().tolist())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert len(eval(out.stdout)) == 4


@pytest.mark.parametrize("activation", ["tanh", "relu", "softplus", "sigmoid"])
def test_every_activation_exports_exactly(activation):
    from snocp.model.net import StructuredDynamics

    torch.manual_seed(0)
    model = StructuredDynamics(3, 2, (8, 8), activation).double()
    ckpt = {"state_dict": model.state_dict(), "nx": 3, "nu": 2, "model": {"hidden": [8, 8], "activation": activation}}
    f = export.dynamics_function(export.weights_from_checkpoint(ckpt), "autodiff")
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=3) * 3, rng.normal(size=2) * 3
    with torch.no_grad():
        ref = model(torch.from_numpy(x), torch.from_numpy(u)).numpy()
    assert np.max(np.abs(np.array(f(x, u)).ravel() - ref)) < 1e-6


def test_state_offset_exports_exactly_and_keeps_A_as_the_jacobian():
    from snocp.model.net import StructuredDynamics

    torch.manual_seed(1)
    offset = (0.0, 0.5, 3.14159265)
    model = StructuredDynamics(3, 1, (8,), "tanh", offset).double()
    ckpt = {
        "state_dict": model.state_dict(),
        "nx": 3,
        "nu": 1,
        "model": {"hidden": [8], "activation": "tanh", "state_offset": list(offset)},
    }
    net = export.weights_from_checkpoint(ckpt)
    f_s, AB = export.dynamics_function(net, "structured"), export.ab_function(net)
    x, u = np.array([0.3, -0.2, 2.9]), np.array([0.7])
    with torch.no_grad():
        ref = model(torch.from_numpy(x), torch.from_numpy(u)).numpy()
    assert np.max(np.abs(np.array(f_s(x, u)).ravel() - ref)) < 1e-6
    A, B = (np.array(m) for m in AB(x, u))
    assert np.allclose(np.array(f_s(x, u)).ravel(), A @ (x - np.array(offset)) + B @ u, atol=1e-12)
    Jx, _ = (np.array(m) for m in _jacobians(f_s)(x, u))
    assert np.max(np.abs(Jx - A)) < 1e-9


def test_wrapped_offset_exports_exactly_is_periodic_and_keeps_A_as_the_jacobian():
    """0.4, model.wrap_offset: x - x_o wrapped to [-pi, pi) in the angle entries. Every exported
    function equals the torch model, the offset factor is 2 pi-periodic in the angle (the subnets'
    inputs are not), and the structured Jacobian is still A (the wrap has derivative 1)."""
    from snocp.model.net import StructuredDynamics

    torch.manual_seed(2)
    offset = (np.pi, 0.0)
    model = StructuredDynamics(2, 1, (8,), "tanh", offset, True, (0,)).double()
    ckpt = {
        "state_dict": model.state_dict(),
        "nx": 2,
        "nu": 1,
        "model": {
            "hidden": [8],
            "activation": "tanh",
            "state_offset": list(offset),
            "control_affine": True,
            "wrap_indices": [0],
        },
    }
    net = export.weights_from_checkpoint(ckpt)
    assert net.wrap_indices == (0,)
    X = np.array([[-np.pi + 0.1, 0.2, np.pi - 0.05, 3 * np.pi + 0.3], [0.3, -1.0, 0.0, 2.0]])
    U = np.array([[0.5, 0.1, -0.2, 1.0]])
    with torch.no_grad():
        ref = model(torch.from_numpy(X.T), torch.from_numpy(U.T)).numpy().T
        dx = model.offset_error(torch.from_numpy(X.T)).numpy().T
        dx_turn = model.offset_error(torch.from_numpy(X.T + [2 * np.pi, 0.0])).numpy().T
    assert np.allclose(dx, dx_turn, atol=1e-12) and np.all(np.abs(dx[0]) <= np.pi)
    assert np.allclose(dx, export.offset_error(X, offset, (0,)), atol=1e-12)  # numpy, as the controller takes it
    for mode in ("structured", "autodiff", "fd"):
        f = export.dynamics_function(net, mode)
        got = np.hstack([np.array(f(X[:, k], U[:, k])) for k in range(X.shape[1])])
        assert np.max(np.abs(got - ref)) < 1e-9, mode
    assert np.max(np.abs(np.array(export.tangent_horizon_function(net, 4)(X, U)[0]) - ref)) < 1e-9
    A, B = model.AB(torch.from_numpy(X.T), torch.from_numpy(U.T))
    for k in range(X.shape[1]):
        Jx, Ju = (np.array(m) for m in _jacobians(export.dynamics_function(net, "structured"))(X[:, k], U[:, k]))
        assert np.max(np.abs(Jx - A[k].detach().numpy())) < 1e-9 and np.max(np.abs(Ju - B[k].detach().numpy())) < 1e-9


def test_codegen_compiles_and_matches_python(small_arm, tmp_path):
    import shutil

    problem, art, _ = small_arm
    if shutil.which("gcc") is None:
        pytest.skip("gcc not available")
    net = export.weights_from_checkpoint(art.checkpoint)
    c_file = export.generate_c(net, tmp_path)
    assert c_file.exists() and c_file.with_suffix(".h").exists()
    so = tmp_path / "snocp_dynamics.so"
    out = subprocess.run(
        ["gcc", "-O2", "-shared", "-fPIC", str(c_file), "-o", str(so), "-lm"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    f_c, jac_c = ca.external("f", str(so)), ca.external("f_jac", str(so))
    f_py = export.load_function(art.export_dir / "dynamics_structured.casadi")
    AB = export.load_function(art.export_dir / "AB.casadi")
    x, u = np.array([0.3, -0.5, 1.1, 0.2]), np.array([0.4, -0.7])
    assert np.allclose(np.array(f_c(x, u)), np.array(f_py(x, u)), atol=1e-12)
    y, Jx, Ju = jac_c(x, u)
    A, B = AB(x, u)
    assert np.allclose(np.array(Jx), np.array(A), atol=1e-12) and np.allclose(np.array(Ju), np.array(B), atol=1e-12)


def test_control_affine_model_has_B_as_the_exact_input_jacobian():
    from snocp.model.net import StructuredDynamics

    torch.manual_seed(2)
    model = StructuredDynamics(3, 2, (8,), "tanh", None, control_affine=True).double()
    ckpt = {
        "state_dict": model.state_dict(),
        "nx": 3,
        "nu": 2,
        "model": {"hidden": [8], "activation": "tanh", "control_affine": True},
    }
    net = export.weights_from_checkpoint(ckpt)
    x, u = np.array([0.3, -0.2, 0.9]), np.array([0.7, -1.1])
    with torch.no_grad():
        ref = model(torch.from_numpy(x), torch.from_numpy(u)).numpy()
    f_ad = export.dynamics_function(net, "autodiff")
    assert np.max(np.abs(np.array(f_ad(x, u)).ravel() - ref)) < 1e-6
    _, Ju = (np.array(m) for m in _jacobians(f_ad)(x, u))  # the exact df/du ...
    B = np.array(export.ab_function(net)(x, u)[1])
    assert np.max(np.abs(Ju - B)) < 1e-12  # ... is B
