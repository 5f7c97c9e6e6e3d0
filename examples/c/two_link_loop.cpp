// A C++ loop around the exported controller of the paper's two-link arm (paper-s1-ks100),
// shaped as a ros2_control controller: configure (allocate and ilc_init), activate
// (ilc_start at the measured joint state) and update(time, period) once per control period.
// ROS is not used here: the state and command interfaces are plain arrays, and the robot is a
// simulated plant (the arm's closed-form dynamics, integrated with RK4 over each period).
//
//   ilc-pin export paper-s1-ks100 --c export/
//   g++ -std=c++17 -O2 -Iexport examples/c/two_link_loop.cpp export/*.o -o two_link_loop
//   ./two_link_loop          # prints the largest |x - x_r| and the estimate's first entry
#include <array>
#include <cmath>
#include <cstdio>
#include <vector>

extern "C" {
#include "ilc_controller.h"
}

namespace {

constexpr int kJoints = 2;
using Joints = std::array<double, kJoints>;

// The paper's arm (Table 1) in its vertical plane: M(q) q'' + C(q, q') q' + G(q) = tau.
struct TwoLinkPlant {
    double m1 = 8.20, m2 = 8.50, l1 = 0.50, l2 = 0.40, I1 = 4.33e-2, I2 = 2.50e-2, g = 9.81;

    Joints acceleration(const Joints &q, const Joints &v, const Joints &tau) const {
        const double lc1 = l1 / 2, lc2 = l2 / 2;
        const double a1 = I1 + m1 * lc1 * lc1 + I2 + m2 * (l1 * l1 + lc2 * lc2);
        const double a2 = m2 * l1 * lc2, a3 = I2 + m2 * lc2 * lc2;
        const double c2 = std::cos(q[1]), h = -a2 * std::sin(q[1]);
        const double M00 = a1 + 2 * a2 * c2, M01 = a3 + a2 * c2, M11 = a3;
        const double G0 = (m1 * lc1 + m2 * l1) * g * std::cos(q[0]) + m2 * lc2 * g * std::cos(q[0] + q[1]);
        const double G1 = m2 * lc2 * g * std::cos(q[0] + q[1]);
        const double b0 = tau[0] - (h * v[1] * v[0] + h * (v[0] + v[1]) * v[1]) - G0;
        const double b1 = tau[1] - (-h * v[0] * v[0]) - G1;
        const double det = M00 * M11 - M01 * M01;
        return {(M11 * b0 - M01 * b1) / det, (M00 * b1 - M01 * b0) / det};
    }

    // one period with the torque held (the robot's zero-order hold), RK4
    void advance(Joints &q, Joints &v, const Joints &tau, double dt) const {
        auto add = [](const Joints &a, const Joints &b, double s) {
            return Joints{a[0] + s * b[0], a[1] + s * b[1]};
        };
        const Joints k1v = acceleration(q, v, tau), k1q = v;
        const Joints k2v = acceleration(add(q, k1q, dt / 2), add(v, k1v, dt / 2), tau);
        const Joints k2q = add(v, k1v, dt / 2);
        const Joints k3v = acceleration(add(q, k2q, dt / 2), add(v, k2v, dt / 2), tau);
        const Joints k3q = add(v, k2v, dt / 2);
        const Joints k4v = acceleration(add(q, k3q, dt), add(v, k3v, dt), tau);
        const Joints k4q = add(v, k3v, dt);
        for (int i = 0; i < kJoints; ++i) {
            q[i] += dt / 6 * (k1q[i] + 2 * k2q[i] + 2 * k3q[i] + k4q[i]);
            v[i] += dt / 6 * (k1v[i] + 2 * k2v[i] + 2 * k3v[i] + k4v[i]);
        }
    }

    std::array<double, 2> tip(const Joints &q) const {
        return {l1 * std::cos(q[0]) + l2 * std::cos(q[0] + q[1]),
                l1 * std::sin(q[0]) + l2 * std::sin(q[0] + q[1])};
    }
};

// What a ros2_control ControllerInterface would hold: the caller-owned state, allocated in
// on_configure (never in the real-time loop), and the interfaces update() reads and writes.
class IlcImpedanceController {
public:
    bool on_configure() {
        if (ilc_nq() != kJoints || ilc_task_dim() != 2) return false;
        state_.assign(ilc_state_size() / sizeof(double), 0.0);
        return ilc_init(state_.data()) == ILC_OK;
    }

    bool on_activate(const Joints &q, const Joints &dq) {
        return ilc_start(state_.data(), q.data(), dq.data()) == ILC_OK;
    }

    // update(time, period): the exported step runs at the nominal period 1 / ILC_RATE, so a
    // controller manager runs this controller at ILC_RATE Hz; a refused tick (non-finite
    // measurements) leaves the state as it was and the last command is held.
    bool update(double /*time*/, double /*period*/) {
        const int code = ilc_step(state_.data(), position.data(), velocity.data(), force.data(),
                                  reference.data(), command.data());
        return code == ILC_OK;
    }

    const double *estimate() const { return ilc_psi(state_.data()); }

    Joints position{}, velocity{}, command{};    // state and command interfaces
    std::array<double, 2> force{}, reference{};  // a force sensor's and a topic's values

private:
    std::vector<double> state_;
};

}  // namespace

int main() {
    const double dt = 1.0 / ILC_RATE, duration = 4.0;
    const double pi = std::acos(-1.0);
    Joints q{pi / 3, -2 * pi / 3}, v{0.0, 0.0};  // the scenario's start: the task origin
    TwoLinkPlant plant;
    const auto origin = plant.tip(q);
    IlcImpedanceController controller;
    if (!controller.on_configure() || !controller.on_activate(q, v)) return 1;
    double worst = 0.0;
    const long ticks = std::lround(duration * ILC_RATE);
    for (long k = 0; k < ticks; ++k) {
        const double t = k * dt, s = t / duration;
        controller.position = q;
        controller.velocity = v;
        controller.force = {0.0, 0.0};              // free space
        controller.reference = {0.0, 0.5 * s * s};  // the task of eq. (43), as the reference
        if (!controller.update(t, dt)) return 2;
        plant.advance(q, v, controller.command, dt);
        const auto x = plant.tip(q);
        const double ex = x[0] - origin[0] - controller.reference[0];
        const double ey = x[1] - origin[1] - controller.reference[1];
        worst = std::fmax(worst, std::sqrt(ex * ex + ey * ey));
    }
    std::printf("ticks %ld, largest |x - x_r| %.12g m, psi[0] %.12g\n", ticks, worst,
                controller.estimate()[0]);
    return 0;
}
