"""View models against independent constructions (ray-plane intersections), the DLT, and
triangulation round trips."""
import numpy as np
import pytest

from vertebraflow.radiography import RadiographError
from vertebraflow.radiography.dlt import calibrate, estimate_matrix
from vertebraflow.radiography.geometry import EosView, ProjectiveView, cone_beam_matrix
from vertebraflow.radiography.simulate import make_view, rotated, view_geometry
from vertebraflow.radiography.triangulate import ray_gap, triangulate

ISO = np.array([3.0, -115.0, 311.0])
RNG = np.random.default_rng(7)
POINTS = ISO + RNG.uniform(-80, 80, (30, 3))


def _detector_hit(source, point, d, s_to_detector):
    """Where the line source -> point meets the detector plane (distance S along d)."""
    t = s_to_detector / ((point - source) @ d)
    return source + t * (point - source)


def _independent_uv(g, points, eos):
    d = np.asarray(g["direction"], float)
    s = np.asarray(g["up"], float)
    a = np.cross(s, d)
    rs, cs = g["pixel_spacing_mm"]
    u0, v0 = g["isocenter_pixel"]
    iso = np.asarray(g["isocenter_mm"], float)
    out = []
    for p in points:
        h = (p - iso) @ s if eos else 0.0  # a slot scanner's source rides at the point's height
        source = iso + h * s - g["source_to_isocenter_mm"] * d
        hit = _detector_hit(source, p, d, g["source_to_detector_mm"])
        centre = source + g["source_to_detector_mm"] * d  # detector point facing the source
        off = hit - centre
        if eos:
            out.append([u0 + off @ a / cs, v0 - h / rs])
        else:
            out.append([u0 + off @ a / cs, v0 - off @ s / rs])
    return np.array(out)


@pytest.mark.parametrize("position", ["PA", "LL", "AP", "RL"])
@pytest.mark.parametrize("model", ["eos", "projective"])
def test_projection_matches_ray_plane_intersection(model, position):
    g = rotated(view_geometry(position, ISO), 7.0, axis=(0.3, 0.2, 1.0))
    view = make_view(model, g)
    np.testing.assert_allclose(view.project(POINTS), _independent_uv(g, POINTS, model == "eos"), atol=1e-8)


@pytest.mark.parametrize("model", ["eos", "projective"])
def test_rays_pass_through_their_points(model):
    view = make_view(model, view_geometry("PA", ISO))
    origins, dirs = view.rays(view.project(POINTS))
    t = ((POINTS - origins) * dirs).sum(1)
    assert (t > 0).all()
    np.testing.assert_allclose(origins + t[:, None] * dirs, POINTS, atol=1e-9)
    for uv, p in zip(view.project(POINTS), POINTS):
        a, b = view.linear_rows(uv)
        np.testing.assert_allclose(a @ p, b, atol=1e-7)


@pytest.mark.parametrize("model", ["eos", "projective"])
def test_triangulation_exact(model):
    views = [make_view(model, view_geometry(p, ISO)) for p in ("PA", "LL")]
    for p in POINTS:
        r = triangulate(views, [v.project(p)[0] for v in views], [1.0, 1.0])
        assert np.abs(r["xyz"] - p).max() < 1e-9
        assert r["ray_gap_mm"] < 1e-9 and max(r["reprojection_px"]) < 1e-9


def test_eos_along_scan_disagreement_is_the_row_difference():
    views = [EosView(**view_geometry(p, ISO)) for p in ("PA", "LL")]
    uvs = [v.project(POINTS[0])[0] for v in views]
    uvs[1] = uvs[1] + [0, 2.0]  # two rows lower in the lateral view
    r = triangulate(views, uvs, [1.0, 1.0])
    assert r["along_scan_mm"] == pytest.approx(2.0 * 0.6)
    assert r["ray_gap_mm"] == pytest.approx(1.2, rel=1e-6)


@pytest.mark.slow
def test_uncertainty_matches_monte_carlo():
    views = [make_view("projective", view_geometry(p, ISO)) for p in ("PA", "LL")]
    views[1] = make_view("projective", rotated(view_geometry("LL", ISO), 20.0))  # not orthogonal: correlated axes
    p, sigma = POINTS[3], 1.5
    clean = [v.project(p)[0] for v in views]
    rng = np.random.default_rng(0)
    est = np.array([triangulate(views, [c + rng.normal(0, sigma, 2) for c in clean], [sigma, sigma])["xyz"]
                    for _ in range(3000)])
    cov = triangulate(views, clean, [sigma, sigma])["cov"]
    emp = np.cov((est - p).T)
    np.testing.assert_allclose(np.sqrt(np.diag(emp)), np.sqrt(np.diag(cov)), rtol=0.06)
    assert abs(emp[0, 1] / np.sqrt(emp[0, 0] * emp[1, 1]) - cov[0, 1] / np.sqrt(cov[0, 0] * cov[1, 1])) < 0.05


def test_behind_source_refused():
    views = [make_view("projective", view_geometry(p, ISO)) for p in ("PA", "LL")]
    behind = ISO + [0, 1500.0, 0]  # behind the PA source (posterior, 1000 mm from the isocentre)
    uvs = [v.project(behind)[0] for v in views]
    with pytest.raises(RadiographError, match="behind the frontal source"):
        triangulate(views, uvs, [1.0, 1.0], where="a.csv, rows 2, 3")


def test_ray_gap_of_a_wrong_correspondence():
    views = [make_view("eos", view_geometry(p, ISO)) for p in ("PA", "LL")]
    uvs = [views[0].project(POINTS[0])[0], views[1].project(POINTS[1])[0]]
    assert ray_gap(views, uvs) > 1.0


def test_dlt_recovers_a_known_matrix(tmp_path):
    m = cone_beam_matrix(**rotated(view_geometry("PA", ISO), 4.0, axis=(1, 0, 0)))
    view = ProjectiveView(m)
    markers = ISO + RNG.uniform(-100, 100, (16, 3))
    uv = view.project(markers)
    est = estimate_matrix(markers, uv)
    np.testing.assert_allclose(est / np.linalg.norm(est[2, :3]), m / np.linalg.norm(m[2, :3]), atol=1e-9)
    path = tmp_path / "markers.csv"
    rows = ["x,y,z,u,v"] + [",".join(str(float(x)) for x in [*p, *q]) for p, q in zip(markers, uv + RNG.normal(0, 0.3, uv.shape))]
    path.write_text("\n".join(rows) + "\n")
    cal, rms, warnings = calibrate(path)
    assert 0.1 < rms < 0.5 and warnings == []
    path.write_text("\n".join(rows[:10]) + "\n")
    assert "barely over-determined" in calibrate(path)[2][0]
    path.write_text("\n".join(rows[:6]) + "\n")
    with pytest.raises(RadiographError, match="5 marker"):
        calibrate(path)
    flat = markers.copy()
    flat[:, 2] = ISO[2]
    path.write_text("x,y,z,u,v\n" + "\n".join(",".join(str(float(x)) for x in [*p, *q]) for p, q in zip(flat, view.project(flat))))
    with pytest.raises(RadiographError, match="coplanar"):
        calibrate(path)


def test_ray_surface_hits_of_a_sphere():
    """A ray through a triangulated sphere crosses it twice, at the analytic chord (within the
    facets' sag)."""
    from skimage.measure import marching_cubes

    from vertebraflow.radiography.triangulate import ray_surface_hits

    g = np.mgrid[-12:12.5:0.5, -12:12.5:0.5, -12:12.5:0.5]
    v, f, _, _ = marching_cubes(np.sqrt((g ** 2).sum(0)), level=10.0, spacing=(0.5, 0.5, 0.5))
    v -= 12.0
    origin, d = np.array([-50.0, 3.13, 4.07]), np.array([1.0, 0.0, 0.0])  # off the grid: no edge hits
    t = ray_surface_hits(origin, d, v, f)
    half = np.sqrt(100 - 3.13 ** 2 - 4.07 ** 2)
    assert len(t) == 2
    np.testing.assert_allclose(t, [50 - half, 50 + half], atol=0.05)
