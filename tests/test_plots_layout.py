"""The course maps' layout (issue 21: plots that explain themselves). When the corridor is
too thin to see, a zoom panel on the narrowest section sits beside the map, never over it,
and the legend hides neither the map, the zoom nor the title. Faults guarded against: the
zoom or the legend drawn over part of the course; a strung-out slalom squeezed into a
narrow column of a mostly blank figure (the committed paths_gen-7-1-slalom.png before)."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402

from agv_mpc.models.course import Course  # noqa: E402
from agv_mpc.sim.plots import (  # noqa: E402
    add_zoom_inset,
    draw_course,
    map_figure,
    map_legend,
    tightest_section,
)

# (north, east) waypoints; a 3 m wide stretch in a 350 m course is invisible at that scale
WIDE = [(0, 0), (-6, 47), (6, 76), (-10, 103), (-2, 131), (-29, 162), (-22, 203), (-44, 226),
        (-52, 259), (-68, 325)]
TALL = [(0, 0), (-48, 8), (-87, 12), (-138, 13), (-184, 17), (-229, 23), (-278, 27), (-345, 32)]


def _course(points, name):
    hw = [6.0] * (len(points) - 1)      # one per segment
    hw[1] = 1.5
    return Course.from_local(points, hw, 8.0, name=name)


def _boxes(course):
    fig, ax, zoom = map_figure(course)
    draw_course(ax, course)
    ax.plot([p[1] for p in course.waypoints_ne_m], [p[0] for p in course.waypoints_ne_m],
            label="a run")
    add_zoom_inset(ax, course, lambda a: None, zoom_ax=zoom)
    map_legend(ax, zoom)
    ax.set_title(f"{course.name}: a title as long as the benchmark's own titles are")
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    boxes = {"map": ax.get_window_extent(r), "zoom": zoom.get_window_extent(r),
             "legend": fig.legends[0].get_window_extent(r), "title": ax.title.get_window_extent(r),
             "figure": fig.bbox}
    plt.close(fig)
    return boxes


@pytest.mark.parametrize("points,name", [(WIDE, "wide"), (TALL, "tall")])
def test_zoom_and_legend_sit_beside_the_map(points, name):
    course = _course(points, name)
    assert tightest_section(course) is not None
    b = _boxes(course)
    for a, c in (("map", "zoom"), ("map", "legend"), ("zoom", "legend"), ("title", "legend")):
        assert not b[a].overlaps(b[c]), (a, c, b[a], b[c])


def test_a_wide_course_fills_the_width_of_its_figure():
    b = _boxes(_course(WIDE, "wide"))
    assert b["map"].width > 0.6 * b["figure"].width      # 0.50 before


def test_course_marks_share_no_colour_with_a_run_line():
    """The start, the finish and the arrival circles are drawn in colours that no run line of
    the benchmark's map gets (one of matplotlib's ten cycle colours per controller). Fault
    guarded against: pure pursuit's red line among red arrival circles and a red finish, and
    Stanley's green beside a green start, on the committed paths_riverside.png."""
    from matplotlib.colors import to_rgb
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    course = _course(WIDE, "wide")
    fig, ax, _ = map_figure(course)
    draw_course(ax, course)
    runs = {to_rgb(f"C{i}") for i in range(10)}        # benchmarks/report.py: C0..C9
    marks = {to_rgb(p.get_edgecolor()) for p in ax.patches if isinstance(p, Circle)}
    for ln in ax.get_lines():
        if isinstance(ln, Line2D) and ln.get_label().startswith(("start", "finish")):
            marks.add(to_rgb(ln.get_color()))
    plt.close(fig)
    assert len(marks) >= 3 and not marks & runs, marks & runs
