/* hostsim._kernels: the host's hot loops in C (physics substeps, ray casts, frame encoders).
 *
 * numpy can only run these as a Python loop of operations on tiny arrays, which dominated a
 * small swarm's host time. Each function does, element by element, exactly the floating-point
 * operations of the numpy formulation it replaced, in the same order, so the results are bit
 * for bit those of the substep-by-substep reference (tests/test_physics_batch.py). Built with
 * -ffp-contract=off (no fused multiply-add) and without -ffast-math: IEEE double arithmetic and
 * the C library's sin and cos, the ones numpy calls.
 *
 * ray_segments_min and ray_bodies_min cast the proximity beams against the walls and obstacle
 * edges and against the other robots' bodies.
 * encode_rab_frames and encode_status_frames write the range-and-bearing and the motor
 * controllers' frames of every robot (numpy's record arrays paid
 * a call per field per tick; the frame layout is the catalogue's, byte for byte).
 * rab_pairs reads every robot's range-and-bearing board; radio_direct puts a tick's clean radio
 * broadcasts in the receivers' inboxes; apply_plain applies a robot's usual answer to its motor
 * controllers (the Python it replaced stays the reference: tests/test_sensors.py,
 * tests/test_radio.py, tests/test_sim.py).
 * motor_run, free_path and first_touch_robots are a control tick's physics without contacts (the
 * wheel motors, the free motion and its travel bound, the first substep a robot may touch the
 * arena or another robot); proximity_ring the whole ring in a world without circles;
 * assemble_bundles, goal_frames and radio_frames write every robot's rx bundle, goal-beacon and
 * RADIO_RX frames. Each has its numpy or Python reference beside its caller, compared in
 * tests/test_physics_batch.py, tests/test_sensors.py, tests/test_sim.py and tests/test_radio.py.
 *
 * Arrays arrive as C-contiguous buffers (float64, or bool as one byte); their sizes are checked
 * against the dimensions passed alongside.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

/* np.maximum and np.minimum of two doubles, as numpy computes them: NaN in a propagates, and a
 * tie (+0.0 against -0.0) gives the second argument. */
static inline double np_max(double a, double b) { return (a > b || a != a) ? a : b; }
static inline double np_min(double a, double b) { return (a < b || a != a) ? a : b; }

static const double PI = 3.141592653589793, TWO_PI = 2.0 * 3.141592653589793;   /* math.pi, 2 math.pi */

/* np.mod(a, 2 pi): fmod, then + 2 pi for a negative remainder, +0.0 for a zero one (NaN stays). */
static inline double mod_two_pi(double a)
{
    double m = fmod(a, TWO_PI);
    if (m != 0.0)
        return m < 0.0 ? m + TWO_PI : m;
    return 0.0;
}

static int check_len(Py_buffer *b, Py_ssize_t items, Py_ssize_t itemsize, const char *name)
{
    if (b->len != items * itemsize) {
        PyErr_Format(PyExc_ValueError, "%s: %zd bytes, expected %zd", name, b->len, items * itemsize);
        return -1;
    }
    return 0;
}

/* One axis a over n_steps substeps from out's row 0: dv = (tgt - v) * alpha clipped to +-dv_max
 * (np.maximum, then np.minimum); v + dv clipped to +-vmax; an axis whose target is 0 (stop) and
 * slower than stop_eps stops; a stuck axis (hold) holds 0. p[a] gains 0.5 * (v_k + v_k+1) * dt per
 * substep, in order (0.0 for a stuck axis). Velocities into out's column a (rows 1..). */
static inline void motor_axis(double *o, double *p, Py_ssize_t a, double tgt, int stop, int hold, double alpha,
                              double dv_max, double vmax, double stop_eps, double dt, Py_ssize_t n_steps,
                              Py_ssize_t n)
{
    double v = o[a], pos = p[a];
    for (Py_ssize_t k = 0; k < n_steps; k++) {
        double dv = np_min(np_max((tgt - v) * alpha, -dv_max), dv_max);
        double nv = np_min(np_max(v + dv, -vmax), vmax);
        if (stop && fabs(nv) < stop_eps) nv = 0.0;
        if (hold) {
            nv = 0.0;
            pos = pos + 0.0;
        } else {
            pos = pos + 0.5 * (v + nv) * dt;
        }
        o[(k + 1) * n + a] = nv;
        v = nv;
    }
    p[a] = pos;
}

/* motor_run(out, setpoint, gain, axis_state, last_cmd, stuck, position, velocity, closed_code,
 *           t_last, watchdog_s, alpha, dv_max, vmax, stop_eps, dt_s, n_steps, n_axes) -> bool
 * hostsim.motors.WheelMotors.run's fast path whole: False, touching nothing, when some
 * closed-loop axis (axis_state == closed_code) would see its watchdog expire by t_last
 * (t_last - last_cmd > watchdog_s; only with n_steps > 0); else each axis follows the target
 * gain * setpoint when closed loop, 0.0 otherwise (np.where), stopping when that target == 0.0,
 * through motor_axis' recurrence (out row 0: the velocities now), and velocity takes the
 * last row; True. axis_state int64, stuck bool, the rest float64, (n_axes,) each. */
static PyObject *motor_run(PyObject *self, PyObject *args)
{
    Py_buffer out, sp, gn, st, lc, sk, pos, vel;
    long long closed;
    double t_last, wd, alpha, dv_max, vmax, stop_eps, dt;
    Py_ssize_t n_steps, n;
    if (!PyArg_ParseTuple(args, "w*y*y*y*y*y*w*w*Ldddddddnn", &out, &sp, &gn, &st, &lc, &sk, &pos, &vel,
                          &closed, &t_last, &wd, &alpha, &dv_max, &vmax, &stop_eps, &dt, &n_steps, &n))
        return NULL;
    PyObject *result = NULL;
    if (check_len(&out, (n_steps + 1) * n, 8, "out") || check_len(&sp, n, 8, "setpoint") ||
        check_len(&gn, n, 8, "gain") || check_len(&st, n, 8, "axis_state") || check_len(&lc, n, 8, "last_cmd") ||
        check_len(&sk, n, 1, "stuck") || check_len(&pos, n, 8, "position") || check_len(&vel, n, 8, "velocity"))
        goto done;
    double *o = (double *)out.buf, *p = (double *)pos.buf, *v = (double *)vel.buf;
    const double *set = (const double *)sp.buf, *g = (const double *)gn.buf, *last = (const double *)lc.buf;
    const int64_t *state = (const int64_t *)st.buf;
    const unsigned char *hold = (const unsigned char *)sk.buf;
    if (n_steps)
        for (Py_ssize_t a = 0; a < n; a++)
            if (state[a] == closed && t_last - last[a] > wd) {
                Py_INCREF(Py_False);
                result = Py_False;
                goto done;
            }
    for (Py_ssize_t a = 0; a < n; a++)
        o[a] = v[a];
    for (Py_ssize_t a = 0; a < n; a++) {
        double tgt = state[a] == closed ? g[a] * set[a] : 0.0;
        motor_axis(o, p, a, tgt, tgt == 0.0, hold[a], alpha, dv_max, vmax, stop_eps, dt, n_steps, n);
    }
    for (Py_ssize_t a = 0; a < n; a++)
        v[a] = o[n_steps * n + a];
    Py_INCREF(Py_True);
    result = Py_True;
done:
    PyBuffer_Release(&out); PyBuffer_Release(&sp); PyBuffer_Release(&gn); PyBuffer_Release(&st);
    PyBuffer_Release(&lc); PyBuffer_Release(&sk); PyBuffer_Release(&pos); PyBuffer_Release(&vel);
    return result;
}

/* diff_drive_substeps(theta0, vel, wheel_radius_m, axle_m, dt_s, dx, dy, theta, n_steps, n)
 * integrate_diff_drive's arithmetic over n_steps substeps: vel (n_steps, n, 2) wheel speeds;
 * writes dx, dy (n_steps, n), the chord of each substep's arc along its mean heading, and theta
 * (n_steps, n), the heading after each, wrapped to (-pi, pi] every substep as wrap_angle does
 * (np.mod's sign rule: fmod, then + 2 pi when the remainder is negative). */
static PyObject *diff_drive_substeps(PyObject *self, PyObject *args)
{
    Py_buffer theta0, vel, dxb, dyb, thb;
    double r, axle, dt;
    Py_ssize_t n_steps, n;
    if (!PyArg_ParseTuple(args, "y*y*dddw*w*w*nn", &theta0, &vel, &r, &axle, &dt, &dxb, &dyb, &thb,
                          &n_steps, &n))
        return NULL;
    PyObject *result = NULL;
    if (check_len(&theta0, n, 8, "theta0") || check_len(&vel, n_steps * n * 2, 8, "vel") ||
        check_len(&dxb, n_steps * n, 8, "dx") || check_len(&dyb, n_steps * n, 8, "dy") ||
        check_len(&thb, n_steps * n, 8, "theta"))
        goto done;
    const double *th0 = (const double *)theta0.buf, *w = (const double *)vel.buf;
    double *dx = (double *)dxb.buf, *dy = (double *)dyb.buf, *tho = (double *)thb.buf;
    for (Py_ssize_t i = 0; i < n; i++) {
        double th = th0[i];
        for (Py_ssize_t k = 0; k < n_steps; k++) {
            double left = w[(k * n + i) * 2] * r, right = w[(k * n + i) * 2 + 1] * r;
            double v = 0.5 * (left + right);
            double dtheta = ((right - left) / axle) * dt;
            double x = dtheta / TWO_PI, sinc;
            if (x == 0.0) {
                sinc = 1.0;                       /* np.sinc is exactly 1 at 0 */
            } else {
                double y = PI * x;
                sinc = sin(y) / y;
            }
            double chord = v * dt * sinc;
            double mid = 0.5 * dtheta + th;
            double wr = mod_two_pi(th + dtheta + PI) - PI;
            if (wr <= -PI) wr += TWO_PI;
            th = wr;
            tho[k * n + i] = wr;
            dx[k * n + i] = chord * cos(mid);
            dy[k * n + i] = chord * sin(mid);
        }
    }
    Py_INCREF(Py_None);
    result = Py_None;
done:
    PyBuffer_Release(&theta0); PyBuffer_Release(&vel); PyBuffer_Release(&dxb);
    PyBuffer_Release(&dyb); PyBuffer_Release(&thb);
    return result;
}

/* np.clip(np.rint(x), lo, hi) as numpy computes it: rint (round half to even), then the bounds. */
static double rint_clip(double x, double lo, double hi) { return np_min(np_max(rint(x), lo), hi); }

/* encode_rab_frames(ids, ranges_m, bearings_rad, counts, n_readings, n_robots, anonymous_id,
 *                   can_id, range_scale, bearing_scale) -> bytes
 * Every robot's RAB_READING frames, as bundle frames (u16 can_id, u8 dlc 8, then the catalogue's
 * "<HHhBB": robot id, range mm, bearing, index, count), robot by robot; a robot that saw nobody
 * gets one frame of zeros with count 0. ids int64, ranges and bearings float64 (n_readings,),
 * counts int64 (n_robots,), each <= 255 (the caller checks). anonymous_id >= 0 replaces every
 * id. Byte for byte hostsim.devices.encode_rab's numpy record layout. */
static PyObject *encode_rab_frames(PyObject *self, PyObject *args)
{
    Py_buffer ids, rng, brg, cnt;
    Py_ssize_t k_all, n;
    long anon, can_id;
    double rscale, bscale;
    if (!PyArg_ParseTuple(args, "y*y*y*y*nnlldd", &ids, &rng, &brg, &cnt, &k_all, &n, &anon, &can_id,
                          &rscale, &bscale))
        return NULL;
    PyObject *result = NULL;
    if (check_len(&ids, k_all, 8, "ids") || check_len(&rng, k_all, 8, "ranges") ||
        check_len(&brg, k_all, 8, "bearings") || check_len(&cnt, n, 8, "counts"))
        goto done;
    const long long *id = (const long long *)ids.buf, *c = (const long long *)cnt.buf;
    const double *r = (const double *)rng.buf, *b = (const double *)brg.buf;
    Py_ssize_t frames = 0, total = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        if (c[i] < 0 || c[i] > 255) {
            PyErr_SetString(PyExc_ValueError, "a range-and-bearing set holds 0 to 255 readings");
            goto done;
        }
        frames += c[i] > 0 ? c[i] : 1;
        total += c[i];
    }
    if (total != k_all) {
        PyErr_SetString(PyExc_ValueError, "counts do not add up to the readings");
        goto done;
    }
    result = PyBytes_FromStringAndSize(NULL, frames * 11);
    if (result == NULL)
        goto done;
    unsigned char *o = (unsigned char *)PyBytes_AS_STRING(result);
    Py_ssize_t j = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        long long k = c[i];
        if (k == 0) {
            o[0] = can_id & 0xFF; o[1] = (can_id >> 8) & 0xFF; o[2] = 8;
            memset(o + 3, 0, 8);
            o += 11;
            continue;
        }
        for (long long q = 0; q < k; q++, j++) {
            unsigned int who = anon >= 0 ? (unsigned int)anon : (unsigned int)(id[j] & 0xFFFF);
            unsigned int mm = (unsigned int)rint_clip(r[j] * rscale, 0.0, 65535.0);
            int bearing = (int)rint_clip(b[j] * bscale, -32767.0, 32767.0);
            unsigned int ub = (unsigned int)bearing & 0xFFFF;
            o[0] = can_id & 0xFF; o[1] = (can_id >> 8) & 0xFF; o[2] = 8;
            o[3] = who & 0xFF; o[4] = (who >> 8) & 0xFF;
            o[5] = mm & 0xFF; o[6] = (mm >> 8) & 0xFF;
            o[7] = ub & 0xFF; o[8] = (ub >> 8) & 0xFF;
            o[9] = (unsigned char)q; o[10] = (unsigned char)k;
            o += 11;
        }
    }
done:
    PyBuffer_Release(&ids); PyBuffer_Release(&rng); PyBuffer_Release(&brg); PyBuffer_Release(&cnt);
    return result;
}

static unsigned char *put_u16(unsigned char *o, unsigned int v) { o[0] = v & 0xFF; o[1] = (v >> 8) & 0xFF; return o + 2; }
static unsigned char *put_u32(unsigned char *o, unsigned long v)
{
    o[0] = v & 0xFF; o[1] = (v >> 8) & 0xFF; o[2] = (v >> 16) & 0xFF; o[3] = (v >> 24) & 0xFF;
    return o + 4;
}
static unsigned char *put_f32(unsigned char *o, double x)
{
    float f = (float)x;                  /* numpy's float64 -> float32 cast: round to nearest */
    uint32_t bits;
    memcpy(&bits, &f, 4);
    return put_u32(o, bits);
}

/* encode_status_frames(counts, vel_rev_s, errors, states, n, cpr, heartbeat, ids) -> bytes
 * Every robot's motor-controller frames, robot by robot, per wheel (left, right): ENCODER_COUNT
 * (shadow count, count in cpr = count mod cpr, floor-mod as numpy's), ENCODER_ESTIMATES (count /
 * cpr and the velocity, as float32) and, with heartbeat, HEARTBEAT (axis error, axis state, 0, 0).
 * counts, errors, states int64 and vel_rev_s float64, all (n, 2); ids the six frame ids (count,
 * estimates, heartbeat of the left wheel, then of the right). Byte for byte
 * hostsim.devices.MotorBoard.status_all's numpy records (integers wrap as numpy's casts do). */
static PyObject *encode_status_frames(PyObject *self, PyObject *args)
{
    Py_buffer cnt, vel, err, st;
    Py_ssize_t n;
    long long cpr;
    int heartbeat;
    long id[6];
    if (!PyArg_ParseTuple(args, "y*y*y*y*nLp(llllll)", &cnt, &vel, &err, &st, &n, &cpr, &heartbeat,
                          &id[0], &id[1], &id[2], &id[3], &id[4], &id[5]))
        return NULL;
    PyObject *result = NULL;
    if (check_len(&cnt, 2 * n, 8, "counts") || check_len(&vel, 2 * n, 8, "vel_rev_s") ||
        check_len(&err, 2 * n, 8, "errors") || check_len(&st, 2 * n, 8, "states"))
        goto done;
    if (cpr <= 0) {
        PyErr_SetString(PyExc_ValueError, "cpr must be > 0");
        goto done;
    }
    Py_ssize_t per_wheel = 2 * 11 + (heartbeat ? 10 : 0);
    result = PyBytes_FromStringAndSize(NULL, n * 2 * per_wheel);
    if (result == NULL)
        goto done;
    unsigned char *o = (unsigned char *)PyBytes_AS_STRING(result);
    const long long *c = (const long long *)cnt.buf, *e = (const long long *)err.buf, *s = (const long long *)st.buf;
    const double *v = (const double *)vel.buf;
    for (Py_ssize_t a = 0; a < 2 * n; a++) {
        int w = (int)(a % 2);
        long long count = c[a], in_cpr = count % cpr;
        if (in_cpr < 0) in_cpr += cpr;                         /* numpy's % takes the divisor's sign */
        o = put_u16(o, (unsigned int)id[3 * w]); *o++ = 8;
        o = put_u32(o, (unsigned long)(uint32_t)count);
        o = put_u32(o, (unsigned long)(uint32_t)in_cpr);
        o = put_u16(o, (unsigned int)id[3 * w + 1]); *o++ = 8;
        o = put_f32(o, (double)count / (double)cpr);
        o = put_f32(o, v[a]);
        if (heartbeat) {
            o = put_u16(o, (unsigned int)id[3 * w + 2]); *o++ = 7;
            o = put_u32(o, (unsigned long)(uint32_t)e[a]);
            *o++ = (unsigned char)s[a]; *o++ = 0; *o++ = 0;
        }
    }
done:
    PyBuffer_Release(&cnt); PyBuffer_Release(&vel); PyBuffer_Release(&err); PyBuffer_Release(&st);
    return result;
}

/* The nearest hit of the ray o + t d on the segments a -> b (ray_segments_min's arithmetic), or inf. */
static inline double segments_near(double ox, double oy, double dx, double dy, const double *a, const double *b,
                                   Py_ssize_t ns, double eps)
{
    double near = INFINITY;
    for (Py_ssize_t k = 0; k < ns; k++) {
        double ex = b[2 * k] - a[2 * k], ey = b[2 * k + 1] - a[2 * k + 1];
        double wx = a[2 * k] - ox, wy = a[2 * k + 1] - oy;
        double denom = dx * ey - dy * ex;
        if (denom == 0.0)
            continue;
        double t = (wx * ey - wy * ex) / denom;
        double u = (wx * dy - wy * dx) / denom;
        if (t >= -eps && u >= 0.0 && u <= 1.0) {
            double v = t > 0.0 ? t : 0.0;         /* np.maximum(t, 0.0): +0.0 for -0.0 */
            if (!(near <= v))                     /* np.min: the smaller */
                near = v;
        }
    }
    return near;
}

/* ray_segments_min(o, d, a, b, best, m, s, eps)
 * Lowers best (m,) to each ray's nearest hit on the segments: rays o + t d (o, d (m, 2)),
 * segments a -> b (a, b (s, 2)). hostsim.world._ray_segments' arithmetic: with e = b - a and
 * w = a - o, denom = d x e (a parallel segment, denom 0, is never hit), t = (w x e) / denom,
 * u = (w x d) / denom; a hit needs t >= -eps and 0 <= u <= 1 and reads max(t, 0); the nearest
 * hit wins, and best keeps its value unless the hit is nearer (np.minimum). */
static PyObject *ray_segments_min(PyObject *self, PyObject *args)
{
    Py_buffer ob, db, ab, bb, best;
    Py_ssize_t m, ns;
    double eps;
    if (!PyArg_ParseTuple(args, "y*y*y*y*w*nnd", &ob, &db, &ab, &bb, &best, &m, &ns, &eps))
        return NULL;
    PyObject *result = NULL;
    if (check_len(&ob, 2 * m, 8, "o") || check_len(&db, 2 * m, 8, "d") || check_len(&ab, 2 * ns, 8, "a") ||
        check_len(&bb, 2 * ns, 8, "b") || check_len(&best, m, 8, "best"))
        goto done;
    const double *o = (const double *)ob.buf, *d = (const double *)db.buf;
    const double *a = (const double *)ab.buf, *b = (const double *)bb.buf;
    double *out = (double *)best.buf;
    for (Py_ssize_t i = 0; i < m; i++) {
        double near = segments_near(o[2 * i], o[2 * i + 1], d[2 * i], d[2 * i + 1], a, b, ns, eps);
        if (!(out[i] <= near))                        /* np.minimum(best, near) */
            out[i] = near;
    }
    Py_INCREF(Py_None);
    result = Py_None;
done:
    PyBuffer_Release(&ob); PyBuffer_Release(&db); PyBuffer_Release(&ab); PyBuffer_Release(&bb);
    PyBuffer_Release(&best);
    return result;
}

/* ray_bodies_min's work on raw arrays (the kernel below and proximity_ring). */
static void bodies_min(const double *p, const double *o, const double *d, double *best, Py_ssize_t n, Py_ssize_t k,
                       double range_m, double r, double eps)
{
    const double step = TWO_PI / (double)k;
    const double reach = range_m + 2.0 * r + 1e-9, reach2 = reach * reach, r2 = r * r;
    for (Py_ssize_t i = 0; i < n; i++) {
        for (Py_ssize_t j = 0; j < n; j++) {
            if (j == i)
                continue;
            double vx = p[3 * j] - p[3 * i], vy = p[3 * j + 1] - p[3 * i + 1];
            if (!(vx * vx + vy * vy < reach2))
                continue;
            double half = asin(np_min(1.0, r / np_max(hypot(vx, vy), 1e-12))) + 1e-7;
            double rel = mod_two_pi(atan2(vy, vx) - p[3 * i + 2]);     /* j's bearing from beam 0 */
            long long lo = (long long)ceil((rel - half) / step);
            long long count = (long long)floor((rel + half) / step) - lo + 1;
            if (count > k) count = k;
            for (long long q = 0; q < count; q++) {
                long long beam = (lo + q) % k;
                if (beam < 0) beam += k;
                Py_ssize_t ray = i * k + (Py_ssize_t)beam;
                double fx = o[2 * ray] - p[3 * j], fy = o[2 * ray + 1] - p[3 * j + 1];
                double b = fx * d[2 * ray] + fy * d[2 * ray + 1];
                double c = fx * fx + fy * fy - r2;
                double disc = b * b - c;
                double root = sqrt(np_max(disc, 0.0));
                double t = c / (b < 0.0 ? root - b : 1.0);
                if (b < 0.0 && disc >= 0.0 && t >= -eps)
                    best[ray] = np_min(best[ray], np_max(t, 0.0));
            }
        }
    }
}

/* ray_bodies_min(p, origins, d, best, n, k, range_m, r, eps)
 * hostsim.sensors.ProximityRing._bodies: lowers best (n * k,) to the entry distance of each beam
 * into another robot's body. Robots p (n, 3); beam b of robot i starts at origins[i k + b] on its
 * rim, direction d[i k + b]. For each pair (i, j), j != i, in row-major order, closer than
 * range_m + 2 r + 1e-9: only the beams within asin(r / |v|) + 1e-7 of j's bearing are tested,
 * with ray_circle_pairs' arithmetic (entry root c / (root - b), hit when b < 0, disc >= 0,
 * t >= -eps, reading max(t, 0)), each beam's best lowered in that order (np.minimum.at). */
static PyObject *ray_bodies_min(PyObject *self, PyObject *args)
{
    Py_buffer pb, ob, db, bb;
    Py_ssize_t n, k;
    double range_m, r, eps;
    if (!PyArg_ParseTuple(args, "y*y*y*w*nnddd", &pb, &ob, &db, &bb, &n, &k, &range_m, &r, &eps))
        return NULL;
    PyObject *result = NULL;
    if (check_len(&pb, 3 * n, 8, "p") || check_len(&ob, 2 * n * k, 8, "origins") ||
        check_len(&db, 2 * n * k, 8, "d") || check_len(&bb, n * k, 8, "best"))
        goto done;
    if (k < 1) {
        PyErr_SetString(PyExc_ValueError, "beams must be >= 1");
        goto done;
    }
    bodies_min((const double *)pb.buf, (const double *)ob.buf, (const double *)db.buf, (double *)bb.buf,
               n, k, range_m, r, eps);
    Py_INCREF(Py_None);
    result = Py_None;
done:
    PyBuffer_Release(&pb); PyBuffer_Release(&ob); PyBuffer_Release(&db); PyBuffer_Release(&bb);
    return result;
}

/* proximity_ring(p, cos_a, sin_a, seg_a, seg_b, out, n, k, ns, r, range_m, eps)
 * hostsim.sensors.ProximityRing.read's geometry in a world without circles: beam b of robot i
 * points along (cos_a, sin_a)[i k + b] (the cosine and sine of theta_i + 2 pi b / k, from numpy)
 * and starts on the rim at (x_i + r cos, y_i + r sin); out (n * k,) gets range_m lowered to the
 * nearest segment hit (World.raycast: ray_segments_min) and then to the nearest other body
 * (ray_bodies_min), each as np.minimum. */
static PyObject *proximity_ring(PyObject *self, PyObject *args)
{
    Py_buffer pb, cb, sb, ab, bb, outb;
    Py_ssize_t n, k, ns;
    double r, range_m, eps;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*w*nnnddd", &pb, &cb, &sb, &ab, &bb, &outb, &n, &k, &ns, &r,
                          &range_m, &eps))
        return NULL;
    PyObject *result = NULL;
    double *o = NULL, *d = NULL, *bodies = NULL;
    Py_ssize_t m = n * k;
    if (check_len(&pb, 3 * n, 8, "p") || check_len(&cb, m, 8, "cos_a") || check_len(&sb, m, 8, "sin_a") ||
        check_len(&ab, 2 * ns, 8, "seg_a") || check_len(&bb, 2 * ns, 8, "seg_b") || check_len(&outb, m, 8, "out"))
        goto done;
    if (k < 1) {
        PyErr_SetString(PyExc_ValueError, "beams must be >= 1");
        goto done;
    }
    const double *p = (const double *)pb.buf, *ca = (const double *)cb.buf, *sa = (const double *)sb.buf;
    const double *a = (const double *)ab.buf, *b = (const double *)bb.buf;
    double *out = (double *)outb.buf;
    o = PyMem_Malloc(sizeof(double) * (size_t)(2 * m + 1));
    d = PyMem_Malloc(sizeof(double) * (size_t)(2 * m + 1));
    bodies = PyMem_Malloc(sizeof(double) * (size_t)(m + 1));
    if (o == NULL || d == NULL || bodies == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    for (Py_ssize_t i = 0; i < n; i++)
        for (Py_ssize_t q = 0; q < k; q++) {
            Py_ssize_t ray = i * k + q;
            double c = ca[ray], sn = sa[ray];
            d[2 * ray] = c;
            d[2 * ray + 1] = sn;
            o[2 * ray] = p[3 * i] + r * c;
            o[2 * ray + 1] = p[3 * i + 1] + r * sn;
            double best = range_m;
            if (ns) {
                double near = segments_near(o[2 * ray], o[2 * ray + 1], c, sn, a, b, ns, eps);
                if (!(best <= near))
                    best = near;
            }
            out[ray] = best;
            bodies[ray] = INFINITY;
        }
    if (n >= 2)
        bodies_min(p, o, d, bodies, n, k, range_m, r, eps);
    for (Py_ssize_t ray = 0; ray < m; ray++)
        out[ray] = np_min(out[ray], bodies[ray]);
    Py_INCREF(Py_None);
    result = Py_None;
done:
    PyMem_Free(o); PyMem_Free(d); PyMem_Free(bodies);
    PyBuffer_Release(&pb); PyBuffer_Release(&cb); PyBuffer_Release(&sb); PyBuffer_Release(&ab);
    PyBuffer_Release(&bb); PyBuffer_Release(&outb);
    return result;
}

/* rab_pairs(poses, alive, range2, n, ids, ranges, bearings, counts, wrap) -> K
 * hostsim.sensors.RangeBearingSensor.read_flat's geometry (without occlusion), robot by robot i,
 * then ascending j != i, both alive: dx = x_j - x_i, dy = y_j - y_i seen when dx*dx + dy*dy <=
 * range2; each reading k: ids[k] = j, ranges[k] = hypot(dx, dy), bearings[k] = atan2(dy, dx) -
 * theta_i, wrapped to (-pi, pi] as kinematics.wrap_angle when wrap; counts[i] = i's readings.
 * poses float64 (n, 3); alive bool (n,); ids int64, ranges, bearings float64 with room for
 * n (n - 1) readings; counts int64 (n,). The operations of the numpy formulation (_pairwise,
 * _within, np.hypot, np.arctan2), element by element. */
static PyObject *rab_pairs(PyObject *self, PyObject *args)
{
    Py_buffer pb, ab, ib, rb, bb, cb;
    double range2;
    Py_ssize_t n;
    int wrap;
    if (!PyArg_ParseTuple(args, "y*y*dnw*w*w*w*p", &pb, &ab, &range2, &n, &ib, &rb, &bb, &cb, &wrap))
        return NULL;
    PyObject *result = NULL;
    if (check_len(&pb, n * 3, 8, "poses") || check_len(&ab, n, 1, "alive") ||
        check_len(&cb, n, 8, "counts"))
        goto done;
    if (ib.len < n * (n - 1) * 8 || rb.len < n * (n - 1) * 8 || bb.len < n * (n - 1) * 8) {
        PyErr_SetString(PyExc_ValueError, "rab_pairs: outputs need room for n (n - 1) readings");
        goto done;
    }
    {
        const double *p = (const double *)pb.buf;
        const unsigned char *ok = (const unsigned char *)ab.buf;
        int64_t *ids = (int64_t *)ib.buf, *counts = (int64_t *)cb.buf;
        double *ranges = (double *)rb.buf, *bearings = (double *)bb.buf;
        Py_ssize_t k = 0;
        for (Py_ssize_t i = 0; i < n; i++) {
            const Py_ssize_t k0 = k;
            if (ok[i]) {
                const double xi = p[3 * i], yi = p[3 * i + 1], thi = p[3 * i + 2];
                for (Py_ssize_t j = 0; j < n; j++) {
                    if (j == i || !ok[j])
                        continue;
                    const double dx = p[3 * j] - xi, dy = p[3 * j + 1] - yi;
                    if (!(dx * dx + dy * dy <= range2))
                        continue;
                    double b = atan2(dy, dx) - thi;
                    if (wrap) {
                        b = mod_two_pi(b + PI) - PI;
                        if (b <= -PI)
                            b += TWO_PI;
                    }
                    ids[k] = j;
                    ranges[k] = hypot(dx, dy);
                    bearings[k] = b;
                    k++;
                }
            }
            counts[i] = k - k0;
        }
        result = PyLong_FromSsize_t(k);
    }
done:
    PyBuffer_Release(&pb); PyBuffer_Release(&ab); PyBuffer_Release(&ib); PyBuffer_Release(&rb);
    PyBuffer_Release(&bb); PyBuffer_Release(&cb);
    return result;
}

/* radio_direct(poses, alive, srcs, range_m, n, items, direct) -> copies
 * hostsim.radio.RadioChannel.broadcast_many's clean path: for each sender srcs[row] (ascending),
 * then each dst ascending, dst != src and alive, hypot(x_dst - x_src, y_dst - y_src) <= range_m:
 * append items[row] (the sender's (src, payload)) to direct[dst]; returns the number of copies.
 * poses float64 (n, 3); alive bool (n,); srcs a list of ints; items a list as long as srcs;
 * direct a list of n lists. The comparison of the numpy formulation (np.hypot of the differences). */
static PyObject *radio_direct(PyObject *self, PyObject *args)
{
    Py_buffer pb, ab;
    PyObject *srcs, *items, *direct;
    double range_m;
    Py_ssize_t n;
    if (!PyArg_ParseTuple(args, "y*y*O!dnO!O!", &pb, &ab, &PyList_Type, &srcs, &range_m, &n, &PyList_Type, &items,
                          &PyList_Type, &direct))
        return NULL;
    PyObject *result = NULL;
    if (check_len(&pb, n * 3, 8, "poses") || check_len(&ab, n, 1, "alive"))
        goto done;
    if (PyList_GET_SIZE(items) != PyList_GET_SIZE(srcs) || PyList_GET_SIZE(direct) != n) {
        PyErr_SetString(PyExc_ValueError, "radio_direct: items must match srcs, direct must have n lists");
        goto done;
    }
    {
        const double *p = (const double *)pb.buf;
        const unsigned char *ok = (const unsigned char *)ab.buf;
        Py_ssize_t copies = 0;
        for (Py_ssize_t row = 0; row < PyList_GET_SIZE(srcs); row++) {
            const Py_ssize_t src = PyLong_AsSsize_t(PyList_GET_ITEM(srcs, row));
            if (src == -1 && PyErr_Occurred())
                goto done;
            if (src < 0 || src >= n) {
                PyErr_Format(PyExc_ValueError, "radio_direct: sender %zd of %zd robots", src, n);
                goto done;
            }
            PyObject *item = PyList_GET_ITEM(items, row);
            const double xs = p[3 * src], ys = p[3 * src + 1];
            for (Py_ssize_t dst = 0; dst < n; dst++) {
                if (dst == src || !ok[dst] || !(hypot(p[3 * dst] - xs, p[3 * dst + 1] - ys) <= range_m))
                    continue;
                PyObject *inbox = PyList_GET_ITEM(direct, dst);
                if (!PyList_Check(inbox) || PyList_Append(inbox, item) < 0) {
                    if (!PyErr_Occurred())
                        PyErr_SetString(PyExc_TypeError, "radio_direct: direct must hold lists");
                    goto done;
                }
                copies++;
            }
        }
        result = PyLong_FromSsize_t(copies);
    }
done:
    PyBuffer_Release(&pb); PyBuffer_Release(&ab);
    return result;
}

static unsigned int get_u16(const unsigned char *p) { return p[0] | (p[1] << 8); }
static unsigned long get_u32(const unsigned char *p)
{
    return (unsigned long)p[0] | ((unsigned long)p[1] << 8) | ((unsigned long)p[2] << 16) | ((unsigned long)p[3] << 24);
}
static double get_f32(const unsigned char *p)
{
    uint32_t bits = (uint32_t)get_u32(p);
    float f;
    memcpy(&f, &bits, 4);
    return (double)f;                    /* struct's "<f": float32 widened exactly */
}

#define PLAIN_MAX_FRAMES 64

/* apply_plain(payload, i, expect_tick, t_s, setpoint, last_cmd, mode, dead, vmax, telemetry, k, n,
 *             (vel_left_id, vel_right_id, radio_id, telemetry_id, done_id, velocity_mode))
 * hostsim.sim.Simulator._apply_plain's effects on robot i's tx bundle, in C: the frames are
 * walked as bus.frames.unpack walks them; the bundle is "plain" when every frame is a wheel's
 * Set_Input_Vel (8 bytes), a RADIO_TX fragment (1-8 bytes), a TELEMETRY (8 bytes) or the one
 * TICK_DONE (8 bytes), and neither of robot i's motor controllers is dead. Returns
 *   None      not plain (nothing done: the general path decides),
 *   False     plain but its TICK_DONE is for another tick than expect_tick (>= 0; -1: any),
 *   (wheels, rejected, tick, overruns, radio)  after writing, frame by frame, each Set_Input_Vel
 *             as MotorBoard.set_input_vel and WheelMotors.set_velocity do (refused outside
 *             velocity control or not finite; rev/s * 2 pi clipped as min(max(v, -vmax), vmax);
 *             the time of the command) and each TELEMETRY value whose index is < k;
 *             radio is the RADIO_TX fragments as [(frag, part), ...] in order, or None.
 * setpoint, last_cmd float64 (n, 2); mode int64 (n, 2); dead bool (n, 2); telemetry float64 (n, k). */
static PyObject *apply_plain(PyObject *self, PyObject *args)
{
    Py_buffer pay, sp, lc, mode, dead, tel;
    Py_ssize_t i, k, n;
    long long expect;
    double t_s, vmax;
    long vel_l, vel_r, radio_id, tel_id, done_id, vel_mode;
    PyObject *result = NULL, *radio = NULL;
    if (!PyArg_ParseTuple(args, "y*nLdw*w*y*y*dw*nn(llllll)", &pay, &i, &expect, &t_s, &sp, &lc, &mode, &dead,
                          &vmax, &tel, &k, &n, &vel_l, &vel_r, &radio_id, &tel_id, &done_id, &vel_mode))
        return NULL;
    if (check_len(&sp, n * 2, 8, "setpoint") || check_len(&lc, n * 2, 8, "last_cmd") ||
        check_len(&mode, n * 2, 8, "mode") || check_len(&dead, n * 2, 1, "dead") ||
        check_len(&tel, n * k, 8, "telemetry"))
        goto done;
    if (i < 0 || i >= n) {
        PyErr_Format(PyExc_ValueError, "robot %zd of %zd", i, n);
        goto done;
    }
    {
        const unsigned char *p = (const unsigned char *)pay.buf;
        const Py_ssize_t end = pay.len;
        const unsigned char *dead_i = (const unsigned char *)dead.buf + 2 * i;
        Py_ssize_t at[PLAIN_MAX_FRAMES], pos = 0, nf = 0, done_at = -1;
        long kind[PLAIN_MAX_FRAMES];
        int dlc[PLAIN_MAX_FRAMES], n_radio = 0;
        /* pass 1: the walk (bus.frames.unpack's), the kinds and lengths; no effect yet */
        while (pos < end) {
            unsigned int id, len;
            if (end - pos < 3 || nf == PLAIN_MAX_FRAMES)
                goto not_plain;
            id = get_u16(p + pos);
            len = p[pos + 2];
            if (len > 8 || id > 0x7FF || pos + 3 + (Py_ssize_t)len > end)
                goto not_plain;                  /* malformed: the general path counts it */
            if (id == (unsigned long)vel_l || id == (unsigned long)vel_r || id == (unsigned long)tel_id) {
                if (len != 8)
                    goto not_plain;
            } else if (id == (unsigned long)radio_id) {
                if (len < 1)
                    goto not_plain;
                n_radio++;
            } else if (id == (unsigned long)done_id) {
                if (len != 8 || done_at >= 0)
                    goto not_plain;
                done_at = nf;
            } else
                goto not_plain;
            at[nf] = pos + 3;
            kind[nf] = id;
            dlc[nf] = (int)len;
            nf++;
            pos += 3 + len;
        }
        if (done_at < 0 || dead_i[0] || dead_i[1])
            goto not_plain;
        {
            const unsigned long tick = get_u32(p + at[done_at]);
            const unsigned int overruns = get_u16(p + at[done_at] + 4);
            double *spv = (double *)sp.buf, *lcv = (double *)lc.buf, *telv = (double *)tel.buf;
            const int64_t *modev = (const int64_t *)mode.buf;
            Py_ssize_t f, wheels = 0, rejected = 0;
            if (expect >= 0 && (unsigned long long)tick != ((unsigned long long)expect & 0xFFFFFFFFULL)) {
                Py_INCREF(Py_False);
                result = Py_False;
                goto done;
            }
            if (n_radio && !(radio = PyList_New(0)))
                goto done;
            /* pass 2: the effects, frame by frame */
            for (f = 0; f < nf; f++) {
                const unsigned char *d = p + at[f];
                if (kind[f] == vel_l || kind[f] == vel_r) {
                    const Py_ssize_t w = 2 * i + (kind[f] == vel_l ? 0 : 1);
                    const double rev_s = get_f32(d);
                    wheels++;
                    if (modev[w] != vel_mode || !isfinite(rev_s))
                        rejected++;
                    else {
                        double v = rev_s * TWO_PI;
                        if (-vmax > v)           /* Python's max(v, -vmax), then min(., vmax) */
                            v = -vmax;
                        if (vmax < v)
                            v = vmax;
                        spv[w] = v;
                        lcv[w] = t_s;
                    }
                } else if (kind[f] == radio_id) {
                    PyObject *item = Py_BuildValue("(iy#)", (int)d[0], (const char *)d + 1, (Py_ssize_t)(dlc[f] - 1));
                    if (!item || PyList_Append(radio, item) < 0) {
                        Py_XDECREF(item);
                        goto done;
                    }
                    Py_DECREF(item);
                } else if (kind[f] == tel_id) {
                    if ((Py_ssize_t)d[0] < k)
                        telv[i * k + d[0]] = get_f32(d + 4);
                }
            }
            result = Py_BuildValue("(nnkIO)", wheels, rejected, tick, overruns, radio ? radio : Py_None);
            goto done;
        }
    }
not_plain:
    Py_INCREF(Py_None);
    result = Py_None;
done:
    Py_XDECREF(radio);
    PyBuffer_Release(&pay); PyBuffer_Release(&sp); PyBuffer_Release(&lc); PyBuffer_Release(&mode);
    PyBuffer_Release(&dead); PyBuffer_Release(&tel);
    return result;
}

/* free_path(x, y, dx, dy, xs, ys, travel, m, n)
 * hostsim.sim.Simulator._move's free motion over m substeps of n robots: xs, ys (m, n) the
 * positions after each substep without collisions (x + dx[0], then + dx[1], ...: np.add.accumulate
 * down the rows), travel (n,) the sum down the rows of hypot(dx, dy), row by row from row 0
 * (np.hypot(dx, dy).sum(axis=0) when n >= 2; for n = 1 numpy sums the one contiguous column
 * pairwise from 8 rows on, and the caller takes numpy's). x, y (n,); dx, dy (m, n); all float64. */
static PyObject *free_path(PyObject *self, PyObject *args)
{
    Py_buffer xb, yb, dxb, dyb, xsb, ysb, tb;
    Py_ssize_t m, n;
    if (!PyArg_ParseTuple(args, "y*y*y*y*w*w*w*nn", &xb, &yb, &dxb, &dyb, &xsb, &ysb, &tb, &m, &n))
        return NULL;
    PyObject *result = NULL;
    if (check_len(&xb, n, 8, "x") || check_len(&yb, n, 8, "y") || check_len(&dxb, m * n, 8, "dx") ||
        check_len(&dyb, m * n, 8, "dy") || check_len(&xsb, m * n, 8, "xs") || check_len(&ysb, m * n, 8, "ys") ||
        check_len(&tb, n, 8, "travel"))
        goto done;
    const double *x = (const double *)xb.buf, *y = (const double *)yb.buf;
    const double *dx = (const double *)dxb.buf, *dy = (const double *)dyb.buf;
    double *xs = (double *)xsb.buf, *ys = (double *)ysb.buf, *tr = (double *)tb.buf;
    for (Py_ssize_t j = 0; j < n; j++) {
        double px = x[j], py = y[j], t = 0.0;
        for (Py_ssize_t s = 0; s < m; s++) {
            double ddx = dx[s * n + j], ddy = dy[s * n + j];
            double h = hypot(ddx, ddy);
            t = s == 0 ? h : t + h;
            px = px + ddx;
            py = py + ddy;
            xs[s * n + j] = px;
            ys[s * n + j] = py;
        }
        tr[j] = t;
    }
    Py_INCREF(Py_None);
    result = Py_None;
done:
    PyBuffer_Release(&xb); PyBuffer_Release(&yb); PyBuffer_Release(&dxb); PyBuffer_Release(&dyb);
    PyBuffer_Release(&xsb); PyBuffer_Release(&ysb); PyBuffer_Release(&tb);
    return result;
}

/* first_touch_robots(xs, ys, travel, m, n, r, touch, arena, lo_x, lo_y, hi_x, hi_y) -> row
 * hostsim.world.World.first_touch's arena walls and robot pairs over m substeps (rows) of n
 * robots' free-path positions xs, ys (m, n) float64, travel (n,) float64: the first row at which
 * a robot is within r + touch of the arena (when arena: x < lo_x, x > hi_x, y < lo_y or
 * y > hi_y, the bounds already moved in by r + touch), or a pair's gap
 * sqrt(ux*ux + uy*uy) - 2r is below touch; m if none. The pairs looked at are those of row 0
 * with dx*dx + dy*dy < reach*reach, reach = 2r + touch + travel_i + travel_j (i < j): the
 * others cannot touch within the travel bound. The operations of the numpy formulation
 * (_first_pair_touch), element by element; the first row found is the same. */
static PyObject *first_touch_robots(PyObject *self, PyObject *args)
{
    Py_buffer xb, yb, tb;
    Py_ssize_t m, n;
    double r, touch, lo_x, lo_y, hi_x, hi_y;
    int arena;
    if (!PyArg_ParseTuple(args, "y*y*y*nnddpdddd", &xb, &yb, &tb, &m, &n, &r, &touch, &arena,
                          &lo_x, &lo_y, &hi_x, &hi_y))
        return NULL;
    PyObject *result = NULL;
    Py_ssize_t *pi = NULL, *pj = NULL;
    if (check_len(&xb, m * n, 8, "xs") || check_len(&yb, m * n, 8, "ys") || check_len(&tb, n, 8, "travel"))
        goto done;
    const double *x = (const double *)xb.buf, *y = (const double *)yb.buf, *tr = (const double *)tb.buf;
    Py_ssize_t first = m;
    if (arena) {
        for (Py_ssize_t t = 0; t < m && first == m; t++)
            for (Py_ssize_t i = 0; i < n; i++) {
                double xv = x[t * n + i], yv = y[t * n + i];
                if (xv < lo_x || xv > hi_x || yv < lo_y || yv > hi_y) {
                    first = t;
                    break;
                }
            }
    }
    if (n >= 2 && first > 0 && m > 0) {
        Py_ssize_t cap = n * (n - 1) / 2, k = 0;
        pi = PyMem_Malloc(sizeof(Py_ssize_t) * (size_t)cap);
        pj = PyMem_Malloc(sizeof(Py_ssize_t) * (size_t)cap);
        if (pi == NULL || pj == NULL) {
            PyErr_NoMemory();
            goto done;
        }
        const double base = 2.0 * r + touch, two_r = 2.0 * r;
        for (Py_ssize_t i = 0; i < n; i++)
            for (Py_ssize_t j = i + 1; j < n; j++) {
                double dx = x[j] - x[i], dy = y[j] - y[i];
                double reach = base + tr[i] + tr[j];
                if (dx * dx + dy * dy < reach * reach) {
                    pi[k] = i;
                    pj[k] = j;
                    k++;
                }
            }
        for (Py_ssize_t t = 0; t < first; t++) {
            const double *xt = x + t * n, *yt = y + t * n;
            int hit = 0;
            for (Py_ssize_t q = 0; q < k; q++) {
                double ux = xt[pj[q]] - xt[pi[q]], uy = yt[pj[q]] - yt[pi[q]];
                if (sqrt(ux * ux + uy * uy) - two_r < touch) {
                    hit = 1;
                    break;
                }
            }
            if (hit) {
                first = t;
                break;
            }
        }
    }
    result = PyLong_FromSsize_t(first);
done:
    PyMem_Free(pi); PyMem_Free(pj);
    PyBuffer_Release(&xb); PyBuffer_Release(&yb); PyBuffer_Release(&tb);
    return result;
}

/* assemble_bundles(alive, status, status_size, rab, rab_off, prox, k, prox_base_id, per, extras,
 *                  radio, clock, n) -> list of n bytes
 * hostsim.sim.Simulator.sense's rx bundles on clean sensor links: robot i's bundle is its motor
 * controllers' part status[i size:(i + 1) size], its range-and-bearing part
 * rab[rab_off[i]:rab_off[i + 1]] (rab_off int64 (n + 1,)), its proximity frames (encoded here as
 * devices.encode_proximity_all does: ceil(k / per) frames of id prox_base_id + f, dlc 2 per,
 * each beam min(max(rint(1000 range), 0), 65535) as <u2, zeros past beam k; prox float64
 * (n, k)), then extras[e][i] for each list of extras (pose, goal frames), radio[i] and clock;
 * b"" for a robot not alive (alive: n bytes, 0 or 1). */
static PyObject *assemble_bundles(PyObject *self, PyObject *args)
{
    Py_buffer al, st, rb, ro, pr, ck;
    Py_ssize_t size, k, per, n;
    long base;
    PyObject *extras, *radio;
    if (!PyArg_ParseTuple(args, "y*y*ny*y*y*nlnO!O!y*n", &al, &st, &size, &rb, &ro, &pr, &k, &base, &per,
                          &PyList_Type, &extras, &PyList_Type, &radio, &ck, &n))
        return NULL;
    PyObject *out = NULL;
    if (check_len(&al, n, 1, "alive") || check_len(&st, n * size, 1, "status") ||
        check_len(&ro, n + 1, 8, "rab_off") || check_len(&pr, n * k, 8, "prox"))
        goto done;
    if (per < 1 || per > 4 || base < 0 || base > 0x7FF) {
        PyErr_SetString(PyExc_ValueError, "bad proximity frame layout");
        goto done;
    }
    Py_ssize_t ne = PyList_GET_SIZE(extras);
    for (Py_ssize_t e = 0; e < ne; e++) {
        PyObject *lst = PyList_GET_ITEM(extras, e);
        if (!PyList_Check(lst) || PyList_GET_SIZE(lst) != n) {
            PyErr_SetString(PyExc_ValueError, "extras: lists of n bytes");
            goto done;
        }
    }
    if (PyList_GET_SIZE(radio) != n) {
        PyErr_SetString(PyExc_ValueError, "radio: a list of n bytes");
        goto done;
    }
    const unsigned char *alive = (const unsigned char *)al.buf;
    const int64_t *off = (const int64_t *)ro.buf;
    const double *prox = (const double *)pr.buf;
    const Py_ssize_t nf = (k + per - 1) / per, psize = nf * (3 + 2 * per);
    out = PyList_New(n);
    if (out == NULL)
        goto done;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *b;
        if (!alive[i]) {
            b = PyBytes_FromStringAndSize(NULL, 0);
        } else {
            if (off[i] < 0 || off[i] > off[i + 1] || off[i + 1] > rb.len) {
                PyErr_SetString(PyExc_ValueError, "rab_off out of range");
                Py_CLEAR(out);
                goto done;
            }
            Py_ssize_t total = size + (Py_ssize_t)(off[i + 1] - off[i]) + psize + ck.len;
            PyObject *ri = PyList_GET_ITEM(radio, i);
            if (!PyBytes_Check(ri)) {
                PyErr_SetString(PyExc_TypeError, "radio: bytes");
                Py_CLEAR(out);
                goto done;
            }
            total += PyBytes_GET_SIZE(ri);
            for (Py_ssize_t e = 0; e < ne; e++) {
                PyObject *x = PyList_GET_ITEM(PyList_GET_ITEM(extras, e), i);
                if (!PyBytes_Check(x)) {
                    PyErr_SetString(PyExc_TypeError, "extras: bytes");
                    Py_CLEAR(out);
                    goto done;
                }
                total += PyBytes_GET_SIZE(x);
            }
            b = PyBytes_FromStringAndSize(NULL, total);
            if (b != NULL) {
                unsigned char *w = (unsigned char *)PyBytes_AS_STRING(b);
                memcpy(w, (const char *)st.buf + i * size, (size_t)size);
                w += size;
                memcpy(w, (const char *)rb.buf + off[i], (size_t)(off[i + 1] - off[i]));
                w += off[i + 1] - off[i];
                for (Py_ssize_t f = 0; f < nf; f++) {
                    long id = base + (long)f;
                    *w++ = (unsigned char)(id & 0xFF);
                    *w++ = (unsigned char)(id >> 8);
                    *w++ = (unsigned char)(2 * per);
                    for (Py_ssize_t q = 0; q < per; q++) {
                        Py_ssize_t beam = f * per + q;
                        double mm = 0.0;
                        if (beam < k)
                            mm = nearbyint(prox[i * k + beam] * 1000.0);   /* np.rint: ties to even */
                        mm = np_min(np_max(mm, 0.0), 65535.0);            /* np.clip(mm, 0, 0xFFFF) */
                        unsigned int v = (unsigned int)mm;
                        *w++ = (unsigned char)(v & 0xFF);
                        *w++ = (unsigned char)(v >> 8);
                    }
                }
                for (Py_ssize_t e = 0; e < ne; e++) {
                    PyObject *x = PyList_GET_ITEM(PyList_GET_ITEM(extras, e), i);
                    memcpy(w, PyBytes_AS_STRING(x), (size_t)PyBytes_GET_SIZE(x));
                    w += PyBytes_GET_SIZE(x);
                }
                memcpy(w, PyBytes_AS_STRING(ri), (size_t)PyBytes_GET_SIZE(ri));
                w += PyBytes_GET_SIZE(ri);
                memcpy(w, ck.buf, (size_t)ck.len);
            }
        }
        if (b == NULL) {
            Py_CLEAR(out);
            goto done;
        }
        PyList_SET_ITEM(out, i, b);
    }
done:
    PyBuffer_Release(&al); PyBuffer_Release(&st); PyBuffer_Release(&rb); PyBuffer_Release(&ro);
    PyBuffer_Release(&pr); PyBuffer_Release(&ck);
    return out;
}

/* goal_frames(poses, goals, n, g, range_m, can_id, range_scale, bearing_scale) -> list of n bytes
 * hostsim.sim.Simulator._goal_frames_all with devices.encode_goal_all: robot i (poses (n, 3))
 * sees goal k (goals (g, 2), where they are now) at dx = gx - x, dy = gy - y, range hypot(dx, dy),
 * bearing atan2(sin(b), cos(b)) of b = atan2(dy, dx) - theta, when range <= range_m; its bundle
 * part is one GOAL_READING frame (id can_id, 8 bytes: <u2 range min(max(rint(range_scale r), 0),
 * 65535), <i2 bearing min(max(rint(bearing_scale b), -32767), 32767), index, count seen, <u2
 * beacon) per goal seen, in goal order, or one frame of zeros when none is seen. */
static PyObject *goal_frames(PyObject *self, PyObject *args)
{
    Py_buffer pb, gb;
    Py_ssize_t n, g;
    double range_m, rs, bs;
    long can_id;
    if (!PyArg_ParseTuple(args, "y*y*nndldd", &pb, &gb, &n, &g, &range_m, &can_id, &rs, &bs))
        return NULL;
    PyObject *out = NULL;
    double *r = NULL, *b = NULL;
    if (check_len(&pb, 3 * n, 8, "poses") || check_len(&gb, 2 * g, 8, "goals"))
        goto done;
    if (g > 255 || can_id < 0 || can_id > 0x7FF) {
        PyErr_SetString(PyExc_ValueError, "goal_frames: at most 255 goals, a classic CAN id");
        goto done;
    }
    const double *p = (const double *)pb.buf, *gp = (const double *)gb.buf;
    r = PyMem_Malloc(sizeof(double) * (size_t)(g + 1));
    b = PyMem_Malloc(sizeof(double) * (size_t)(g + 1));
    if (r == NULL || b == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    out = PyList_New(n);
    if (out == NULL)
        goto done;
    for (Py_ssize_t i = 0; i < n; i++) {
        Py_ssize_t seen = 0;
        for (Py_ssize_t k = 0; k < g; k++) {
            double dx = gp[2 * k] - p[3 * i], dy = gp[2 * k + 1] - p[3 * i + 1];
            r[k] = hypot(dx, dy);
            double a = atan2(dy, dx) - p[3 * i + 2];
            b[k] = atan2(sin(a), cos(a));
            seen += r[k] <= range_m;
        }
        Py_ssize_t frames = seen ? seen : 1;
        PyObject *bytes = PyBytes_FromStringAndSize(NULL, frames * 11);
        if (bytes == NULL) {
            Py_CLEAR(out);
            goto done;
        }
        unsigned char *w = (unsigned char *)PyBytes_AS_STRING(bytes);
        memset(w, 0, (size_t)(frames * 11));
        if (!seen) {
            w[0] = (unsigned char)(can_id & 0xFF); w[1] = (unsigned char)(can_id >> 8); w[2] = 8;
        }
        Py_ssize_t idx = 0;
        for (Py_ssize_t k = 0; k < g; k++) {
            if (!(r[k] <= range_m))
                continue;
            double rm = np_min(np_max(nearbyint(r[k] * rs), 0.0), 65535.0);
            double bq = np_min(np_max(nearbyint(b[k] * bs), -32767.0), 32767.0);
            unsigned int ru = (unsigned int)rm;
            int bi = (int)bq;
            unsigned int bu = (unsigned int)(bi & 0xFFFF);
            w[0] = (unsigned char)(can_id & 0xFF); w[1] = (unsigned char)(can_id >> 8); w[2] = 8;
            w[3] = (unsigned char)(ru & 0xFF); w[4] = (unsigned char)(ru >> 8);
            w[5] = (unsigned char)(bu & 0xFF); w[6] = (unsigned char)(bu >> 8);
            w[7] = (unsigned char)idx; w[8] = (unsigned char)seen;
            w[9] = (unsigned char)(k & 0xFF); w[10] = (unsigned char)(k >> 8);
            w += 11;
            idx++;
        }
        PyList_SET_ITEM(out, i, bytes);
    }
done:
    PyMem_Free(r); PyMem_Free(b);
    PyBuffer_Release(&pb); PyBuffer_Release(&gb);
    return out;
}

/* radio_frames(due, alive, rx_seq, can_id, chunk, max_payload) -> list of bytes
 * hostsim.sim.Simulator._radio_frames' loop: due[i] the (src, payload) copies robot i's radio
 * hands over this tick; robot i's part is their RADIO_RX frames in that order (b"" when it is
 * not alive or got none). Each distinct (src, payload) is encoded once (a dict, equality as
 * Python's) with the sequence number rx_seq[src], which then steps by 1 mod 4 (rx_seq, a list,
 * is updated); its frames as devices.encode_radio_rx writes them: fragments of ``chunk`` bytes
 * (one, possibly empty, when the payload fits), each a frame header (id can_id, length 3 +
 * fragment), the <u2 source, the fragment byte seq << 6 | index << 3 | (count - 1) (just
 * seq << 6 for a single one) and the fragment. alive: n bytes. */
static PyObject *radio_frames(PyObject *self, PyObject *args)
{
    PyObject *due, *rx_seq;
    Py_buffer al;
    long can_id;
    Py_ssize_t chunk, max_payload;
    if (!PyArg_ParseTuple(args, "O!y*O!lnn", &PyList_Type, &due, &al, &PyList_Type, &rx_seq, &can_id, &chunk,
                          &max_payload))
        return NULL;
    PyObject *out = NULL, *cache = NULL, *frames = NULL;
    Py_ssize_t n = PyList_GET_SIZE(due);
    if (check_len(&al, n, 1, "alive"))
        goto done;
    if (chunk < 1 || chunk > 5 || can_id < 0 || can_id > 0x7FF) {
        PyErr_SetString(PyExc_ValueError, "radio_frames: bad frame layout");
        goto done;
    }
    const unsigned char *alive = (const unsigned char *)al.buf;
    cache = PyDict_New();
    out = PyList_New(n);
    if (cache == NULL || out == NULL)
        goto fail;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *items = PyList_GET_ITEM(due, i);
        if (!PyList_Check(items)) {
            PyErr_SetString(PyExc_TypeError, "radio_frames: due is a list of lists");
            goto fail;
        }
        Py_ssize_t k = PyList_GET_SIZE(items);
        if (!k || !alive[i]) {
            PyObject *e = PyBytes_FromStringAndSize(NULL, 0);
            if (e == NULL)
                goto fail;
            PyList_SET_ITEM(out, i, e);
            continue;
        }
        frames = PyList_New(k);
        if (frames == NULL)
            goto fail;
        for (Py_ssize_t q = 0; q < k; q++) {
            PyObject *item = PyList_GET_ITEM(items, q);
            PyObject *frame = PyDict_GetItemWithError(cache, item);       /* borrowed */
            if (frame == NULL) {
                if (PyErr_Occurred())
                    goto fail;
                if (!PyTuple_Check(item) || PyTuple_GET_SIZE(item) != 2 || !PyBytes_Check(PyTuple_GET_ITEM(item, 1))) {
                    PyErr_SetString(PyExc_TypeError, "radio_frames: items are (src, payload bytes)");
                    goto fail;
                }
                Py_ssize_t src = PyLong_AsSsize_t(PyTuple_GET_ITEM(item, 0));
                if (src == -1 && PyErr_Occurred())
                    goto fail;
                if (src < 0 || src >= PyList_GET_SIZE(rx_seq) || src > 0xFFFF) {
                    PyErr_SetString(PyExc_ValueError, "radio_frames: a source outside rx_seq");
                    goto fail;
                }
                PyObject *payload = PyTuple_GET_ITEM(item, 1);
                Py_ssize_t len = PyBytes_GET_SIZE(payload);
                if (len > max_payload) {
                    PyErr_Format(PyExc_ValueError, "radio payload of %zd bytes exceeds %zd", len, max_payload);
                    goto fail;
                }
                long seq = PyLong_AsLong(PyList_GET_ITEM(rx_seq, src));
                if (seq == -1 && PyErr_Occurred())
                    goto fail;
                PyObject *next = PyLong_FromLong((seq + 1) & 3);
                if (next == NULL || PyList_SetItem(rx_seq, src, next) < 0)    /* steals next */
                    goto fail;
                Py_ssize_t count = len <= chunk ? 1 : (len + chunk - 1) / chunk;
                PyObject *f = PyBytes_FromStringAndSize(NULL, 6 * count + len);
                if (f == NULL)
                    goto fail;
                unsigned char *w = (unsigned char *)PyBytes_AS_STRING(f);
                const unsigned char *pl = (const unsigned char *)PyBytes_AS_STRING(payload);
                for (Py_ssize_t j = 0; j < count; j++) {
                    Py_ssize_t part = count == 1 ? len : (j == count - 1 ? len - j * chunk : chunk);
                    unsigned int fb = count == 1 ? (unsigned int)((seq & 3) << 6)
                                                 : (unsigned int)(((seq & 3) << 6) | (j << 3) | (count - 1));
                    w[0] = (unsigned char)(can_id & 0xFF); w[1] = (unsigned char)(can_id >> 8);
                    w[2] = (unsigned char)(3 + part);
                    w[3] = (unsigned char)(src & 0xFF); w[4] = (unsigned char)(src >> 8);
                    w[5] = (unsigned char)fb;
                    memcpy(w + 6, pl + j * chunk, (size_t)part);
                    w += 6 + part;
                }
                int bad = PyDict_SetItem(cache, item, f);
                Py_DECREF(f);                            /* the cache holds it */
                if (bad < 0)
                    goto fail;
                frame = f;
            }
            Py_INCREF(frame);
            PyList_SET_ITEM(frames, q, frame);
        }
        PyObject *joined;
        if (k == 1) {
            joined = PyList_GET_ITEM(frames, 0);
            Py_INCREF(joined);
        } else {
            Py_ssize_t total = 0;
            for (Py_ssize_t q = 0; q < k; q++)
                total += PyBytes_GET_SIZE(PyList_GET_ITEM(frames, q));
            joined = PyBytes_FromStringAndSize(NULL, total);
            if (joined != NULL) {
                char *w = PyBytes_AS_STRING(joined);
                for (Py_ssize_t q = 0; q < k; q++) {
                    PyObject *f = PyList_GET_ITEM(frames, q);
                    memcpy(w, PyBytes_AS_STRING(f), (size_t)PyBytes_GET_SIZE(f));
                    w += PyBytes_GET_SIZE(f);
                }
            }
        }
        Py_CLEAR(frames);
        if (joined == NULL)
            goto fail;
        PyList_SET_ITEM(out, i, joined);
    }
    goto done;
fail:
    Py_CLEAR(out);
done:
    Py_XDECREF(frames);
    Py_XDECREF(cache);
    PyBuffer_Release(&al);
    return out;
}

static PyMethodDef methods[] = {
    {"motor_run", motor_run, METH_VARARGS, "The wheel motors over a control tick's substeps, when no watchdog expires."},
    {"diff_drive_substeps", diff_drive_substeps, METH_VARARGS, "Differential-drive arcs over substeps."},
    {"encode_rab_frames", encode_rab_frames, METH_VARARGS, "Every robot's RAB_READING bundle frames."},
    {"encode_status_frames", encode_status_frames, METH_VARARGS, "Every robot's motor-controller frames."},
    {"ray_segments_min", ray_segments_min, METH_VARARGS, "Rays against segments: the nearest hits."},
    {"ray_bodies_min", ray_bodies_min, METH_VARARGS, "Proximity beams against the other robots' bodies."},
    {"proximity_ring", proximity_ring, METH_VARARGS, "Every robot's proximity beams against walls, edges and the other bodies."},
    {"rab_pairs", rab_pairs, METH_VARARGS, "The range-and-bearing readings of every robot."},
    {"radio_direct", radio_direct, METH_VARARGS, "A tick's clean radio broadcasts into the receivers' inboxes."},
    {"free_path", free_path, METH_VARARGS, "A control tick's free motion: positions after each substep, travel bounds."},
    {"first_touch_robots", first_touch_robots, METH_VARARGS, "The first substep a robot may touch the arena or another robot."},
    {"assemble_bundles", assemble_bundles, METH_VARARGS, "Every robot's rx bundle on clean sensor links."},
    {"goal_frames", goal_frames, METH_VARARGS, "Every robot's goal-beacon frames."},
    {"radio_frames", radio_frames, METH_VARARGS, "Every robot's RADIO_RX frames of the copies due."},
    {"apply_plain", apply_plain, METH_VARARGS, "A robot's usual tx bundle applied to its motor controllers."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernels", NULL, -1, methods};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
