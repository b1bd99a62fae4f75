"""Drawing of the CPA bicycle with pygame: a rear view (lean and steer), a top view of the
path with the heading, and speed bars. Works headless: ``rgb_array`` draws on plain
``pygame.Surface`` objects and never opens a display.
"""

from __future__ import annotations

import math
import os

import numpy as np

from ..model.bicycle import ALPHA, PSI, THETA

__all__ = ["BicycleRenderer"]

WIDTH, HEIGHT = 640, 420
BG = (245, 245, 240)
INK = (30, 30, 30)
GREY = (150, 150, 150)
FRAME = (40, 90, 170)
FORK = (200, 90, 30)
TYRE = (20, 20, 20)
GREEN = (40, 160, 60)
RED = (200, 40, 40)
PATH = (90, 90, 200)
COURSE = (215, 215, 205)


def _import_pygame():
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        import pygame
    except ImportError as e:  # pragma: no cover
        from gymnasium.error import DependencyNotInstalled

        raise DependencyNotInstalled("rendering needs pygame: pip install pygame") from e
    return pygame


class BicycleRenderer:
    """Draws one frame per ``draw(data)`` call; ``data`` is ``CPABicycleEnv._render_data()``."""

    def __init__(self, mode: str, fps: float = 50.0, size=(WIDTH, HEIGHT)):
        if mode not in ("human", "rgb_array"):
            raise ValueError(f"render_mode must be 'human' or 'rgb_array', got {mode!r}")
        self.mode = mode
        self.fps = fps
        self.size = size
        self.pg = pg = _import_pygame()
        pg.font.init()
        self.font = pg.font.Font(None, 20)
        self.big = pg.font.Font(None, 24)
        self.surf = pg.Surface(size)
        self.window = None
        self.clock = None

    # ------------------------------------------------------------------ public
    def draw(self, d: dict):
        """Draw the frame described by ``d`` (state, target and heading)."""
        pg = self.pg
        s = self.surf
        s.fill(BG)
        w, h = self.size
        split, bottom = int(w * 0.45), int(h * 0.78)
        for view, rect in (
            (self._rear_view, pg.Rect(0, 0, split, bottom)),
            (self._top_view, pg.Rect(split, 0, w - split, bottom)),
            (self._speed_bar, pg.Rect(0, bottom, w, h - bottom)),
        ):
            s.set_clip(rect)  # a steep lean must not draw over the next panel
            view(d, rect)
        s.set_clip(None)
        pg.draw.line(s, GREY, (split, 8), (split, bottom - 8), 1)
        pg.draw.line(s, GREY, (8, bottom), (w - 8, bottom), 1)
        if self.mode == "human":
            if self.window is None:
                pg.display.init()
                pg.display.set_caption("CPABicycle-v0")
                self.window = pg.display.set_mode(self.size)
                self.clock = pg.time.Clock()
            self.window.blit(s, (0, 0))
            pg.event.pump()
            pg.display.flip()
            self.clock.tick(self.fps)
            return None
        return np.transpose(pg.surfarray.array3d(s), (1, 0, 2)).copy()

    def close(self):
        """Close the window, if any."""
        if self.window is not None:
            self.pg.display.quit()
            self.window = None

    # ------------------------------------------------------------------ panels
    def _text(self, txt, pos, color=INK, font=None):
        self.surf.blit((font or self.font).render(txt, True, color), pos)

    def _rear_view(self, d, rect):
        """Seen from behind: the frame leans by alpha (positive, leaning left, to the viewer's
        left); the handlebar turns about the steering axis, so its apparent width shrinks with
        cos(psi) and the bar end that comes towards the viewer is drawn thicker."""
        pg, s = self.pg, self.surf
        st, p = d["state"], d["params"]
        alpha, psi = float(st[ALPHA]), float(st[PSI])
        self._text("rear view", (rect.x + 8, rect.y + 6), GREY)
        ground = rect.bottom - 30
        cx = rect.centerx
        pg.draw.line(s, INK, (rect.x + 10, ground), (rect.right - 10, ground), 2)
        top_m = max(p.z_rear_frame, p.z_front_frame) + 0.25  # handlebar height, m
        scale = (ground - rect.y - 50) / top_m

        def pt(lat, up):  # bike-plane coordinates (lateral to the left, up) -> screen
            x = -lat * math.cos(alpha) - up * math.sin(alpha)
            z = -lat * math.sin(alpha) + up * math.cos(alpha)
            return (cx + x * scale, ground - z * scale)

        # max-roll guide lines
        for sgn in (-1, 1):
            a = sgn * d["max_roll"]
            pg.draw.line(
                s,
                (225, 200, 200),
                (cx, ground),
                (cx - math.sin(a) * scale * top_m, ground - math.cos(a) * scale * top_m),
            )
        rw = p.R + p.r
        pg.draw.line(s, TYRE, pt(0, 0), pt(0, 2 * rw), max(3, int(2 * p.r * scale) + 3))
        pg.draw.line(s, FRAME, pt(0, rw), pt(0, top_m), 7)  # seat tube / frame
        pg.draw.circle(s, FRAME, [int(v) for v in pt(0, p.z_rear_frame)], 9)
        # handlebar, rotated by psi about the (nearly upright) steering axis
        hw = 0.18
        c = math.cos(psi)
        left, right = pt(hw * c, top_m), pt(-hw * c, top_m)
        pg.draw.line(s, FORK, left, right, 5)
        near = left if psi < 0 else right  # steering left brings the right end nearer
        pg.draw.circle(s, FORK, [int(v) for v in near], 7)
        self._text(f"roll  {math.degrees(alpha):+6.1f} deg", (rect.x + 8, rect.y + 26))
        self._text(f"steer {math.degrees(psi):+6.1f} deg", (rect.x + 8, rect.y + 44))
        # steer gauge: arrow turning with psi
        gx, gy, gr = rect.right - 40, rect.y + 40, 22
        pg.draw.circle(s, GREY, (gx, gy), gr, 1)
        pg.draw.line(s, FORK, (gx, gy), (gx - gr * math.sin(psi), gy - gr * math.cos(psi)), 3)
        self._text("steer", (gx - 18, gy + gr + 2), GREY)

    def _top_view(self, d, rect):
        """Seen from above, x forward at the start (screen right), y to the left (screen up)."""
        pg, s = self.pg, self.surf
        st = d["state"]
        self._text("top view (path)", (rect.x + 8, rect.y + 6), GREY)
        path = np.asarray(d["path"], dtype=float).reshape(-1, 2)
        front = np.asarray(d["front_contact"], dtype=float)
        pts = np.vstack([path, st[None, :2], front[None, :]])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        centre = 0.5 * (lo + hi)
        span = max(float(np.max(hi - lo)) + 1.0, 3.0)
        inner = min(rect.width, rect.height) - 40
        scale = inner / span
        ox, oy = rect.centerx, rect.centery + 8

        def sp(xy):
            return (ox + (xy[0] - centre[0]) * scale, oy - (xy[1] - centre[1]) * scale)

        # 1 m grid ticks
        g0 = np.floor(centre - span / 2)
        for k in range(int(span) + 2):
            gx = sp((g0[0] + k, centre[1]))[0]
            gy = sp((centre[0], g0[1] + k))[1]
            if rect.x < gx < rect.right:
                pg.draw.line(s, (230, 230, 225), (gx, rect.y + 24), (gx, rect.bottom - 4))
            if rect.y + 24 < gy < rect.bottom:
                pg.draw.line(s, (230, 230, 225), (rect.x + 4, gy), (rect.right - 4, gy))
        course = d.get("course")
        if course is not None:  # the path task's course, clipped to the view
            view = np.all(np.abs(course - centre) <= span / 2 + 0.5, axis=1)
            if view.sum() >= 2:
                pg.draw.lines(s, COURSE, False, [sp(q) for q in course[view][::5]], 6)
        if len(path) >= 2:
            pg.draw.lines(s, PATH, False, [sp(q) for q in path], 2)
        theta, psi = float(st[THETA]), float(st[PSI])
        rear = st[:2]
        pg.draw.line(s, FRAME, sp(rear), sp(front), 4)
        wl = 0.12
        hd = np.array([math.cos(theta), math.sin(theta)])
        pg.draw.line(s, TYRE, sp(rear - wl * hd), sp(rear + wl * hd), 5)
        fd = np.array([math.cos(theta + psi), math.sin(theta + psi)])
        pg.draw.line(s, FORK, sp(front - wl * fd), sp(front + wl * fd), 5)
        tip = front + 0.35 * hd
        pg.draw.line(s, GREEN, sp(front), sp(tip), 2)
        a, b = sp(tip), sp(tip - 0.1 * hd + 0.06 * np.array([-hd[1], hd[0]]))
        c = sp(tip - 0.1 * hd - 0.06 * np.array([-hd[1], hd[0]]))
        pg.draw.polygon(s, GREEN, [a, b, c])
        self._text(f"heading {math.degrees(theta):+7.1f} deg", (rect.x + 8, rect.y + 24))
        self._text(f"t = {d['time']:5.2f} s", (rect.right - 80, rect.y + 6), GREY)

    def _speed_bar(self, d, rect):
        pg, s = self.pg, self.surf
        v, vt, vw, vmax = d["speed"], d["target_speed"], d["weave_speed"], d["speed_bound"]
        x0, x1 = rect.x + 20, rect.right - 20
        y0 = rect.y + 34
        bh = 18

        def sx(val):
            return x0 + (x1 - x0) * min(max(val / vmax, 0.0), 1.0)

        pg.draw.rect(s, (225, 225, 220), (x0, y0, x1 - x0, bh))
        over = math.isfinite(vw) and v > vw
        pg.draw.rect(s, RED if over else FRAME, (x0, y0, sx(v) - x0, bh))
        pg.draw.line(s, GREEN, (sx(vt), y0 - 6), (sx(vt), y0 + bh + 6), 4)
        if math.isfinite(vw):
            pg.draw.line(s, RED, (sx(vw), y0 - 6), (sx(vw), y0 + bh + 6), 2)
        txt = f"speed {v:5.2f} m/s   target {vt:5.2f} m/s"
        if math.isfinite(vw):
            txt += f"   weave {vw:5.2f} m/s"
        self._text(txt, (x0, rect.y + 10), INK, self.big)
        self._text("green: target   red: self-stable (weave) speed", (x0, y0 + bh + 8), GREY)
