#pragma once
// Adaptive-optics residuals in the Fourier (PSD-based) approach: the spatial power spectrum of the phase left
// by an AO loop, phase screens drawn from it, and long-exposure images averaged over many screens.
//
// Formulas (f = (f_x, f_y) in cycles per metre on the pupil, phases in radians at the science wavelength λ):
// - von Kármán turbulence: Φ(f) = 0.0229·r0^(−5/3)·(|f|² + 1/L0²)^(−11/6), r0 at λ, r0(λ) = r0(500 nm)·(λ/500 nm)^(6/5)
//   and r0(500 nm) = 0.98·500 nm / seeing (Roddier 1981, Prog. Opt. 19, 281; Sasiela 1994).
// - fitting error: Φ(f) outside the DM's control region, |f_x|, |f_y| ≤ f_c = N/(2D) for N actuators across D
//   (a square for a Fried-geometry Shack–Hartmann; a disk of radius f_c optionally). Inside the region the loop
//   leaves the terms below (Rigaut, Véran & Lai 1998, SPIE 3353, 1038; Jolissaint, Véran & Conan 2006, JOSA A
//   23, 382).
// - servo-lag error: each layer l (weight c_l, wind v_l) moves frequency f at ν = f·v_l; a pure-delay integrator
//   (gain g, loop rate F, delay d frames, z = exp(2πiν/F), H = g·z^(−d)/(1 − z^(−1))) leaves |1/(1 + H)|² of it:
//   Φ_servo(f) = Φ(f)·Σ_l c_l·|1/(1 + H(f·v_l))|².
// - aliasing of a Shack–Hartmann with pitch d = D/N (least-squares Fourier reconstructor, sub-aperture
//   averaging): Φ_alias(f) = a·Σ_{(m,n)≠0} |f·f_mn|²/|f|⁴ · ρ_m(f_x)²·ρ_n(f_y)² · Φ(f_mn), f_mn = f − (m, n)/d,
//   ρ_m(f_x) = f_x/(f_x − m/d) for m ≠ 0 and 1 for m = 0 (Rigaut et al. 1998, eq. 11); a ≤ 1 is the reduction by a
//   spatial filter in front of the lenslets (Poyneer & Macintosh 2004, JOSA A 21, 810). A pyramid is taken
//   to have no aliasing. The aliased signal is not filtered in time (it is mostly at low temporal frequency).
// - chromatic error: the loop measures at λ_wfs the optical path (n(λ_wfs) − 1)·∫ρ and corrects it at λ, which
//   leaves Φ(f)·((n(λ) − n(λ_wfs))/(n(λ_wfs) − 1))² inside the region, with the refractive index of standard air
//   of Ciddor 1996 (Appl. Opt. 35, 1566, eq. 1). Differential refraction and anisoplanatism (zenith angle,
//   off-axis sources) are not modelled; for an on-axis star the layer heights do not enter.
// - WFS noise is not modelled (a bright star); the tip-tilt loop is part of the same model.
// Halo: in the small-phase regime a residual phase of PSD Φ makes, around a star of normalised peak 1, a mean
// intensity Φ(α/λ)·Σ(P·L)²·dA / (Σ P·L·dA)² at angle α (P the entrance amplitude, L the Lyot stop; for a clear
// pupil of area A that is Φ/A).

#include <cmath>
#include <complex>
#include <cstdint>
#include <functional>
#include <random>
#include <vector>

#include "darkhole/core/mft.hpp"
#include "darkhole/core/random.hpp"
#include "darkhole/core/parallel.hpp"
#include "darkhole/optics/optical_model.hpp"

namespace darkhole {

/// One turbulent layer: its share of the C_n² integral, height and wind.
struct TurbulentLayer {
    /// Share of the C_n² integral (normalised over the layers).
    double weight = 1.0;
    /// Height, m.
    double height_m = 0.0;
    /// Wind speed, m/s.
    double wind_speed_m_s = 10.0;
    /// Direction the wind blows to, radians from the pupil's x axis.
    double wind_direction_rad = 0.0;
};

/// The atmosphere above the telescope, at zenith.
struct Atmosphere {
    /// Seeing (FWHM of the seeing disk) at 500 nm, arcseconds.
    double seeing_arcsec = 0.85;
    /// Outer scale, m.
    double outer_scale_m = 25.0;
    /// Weights are normalised to sum to 1.
    std::vector<TurbulentLayer> layers = {TurbulentLayer{}};

    /// Fried parameter at `wavelength_m`.
    [[nodiscard]] double r0_m(double wavelength_m) const {
        constexpr double arcsec = pi / (180.0 * 3600.0);
        return 0.98 * 500e-9 / (seeing_arcsec * arcsec) * std::pow(wavelength_m / 500e-9, 1.2);
    }
};

/// Wavefront sensors of the model: a Shack–Hartmann aliases, a pyramid is taken not to.
enum class WavefrontSensor { shack_hartmann, pyramid };
/// Shape of the band the DM controls: a square (Fried geometry) or a disk of the same radius.
enum class ControlRegion { square, disk };

/// An AO loop: DM sampling, sensor, temporal behaviour and the wavelength it senses at.
struct AoSystem {
    /// Actuators (and sub-apertures) across the pupil: control radius N/2 λ/D.
    int actuators_across = 40;
    /// Shape of the controlled band of spatial frequencies.
    ControlRegion control_region = ControlRegion::square;
    /// The sensor.
    WavefrontSensor sensor = WavefrontSensor::shack_hartmann;
    /// Factor (0 … 1) on the Shack–Hartmann aliasing, for a spatial filter; ignored for a pyramid.
    double aliasing_factor = 1.0;
    /// Loop frequency, Hz.
    double loop_frequency_hz = 1380.0;
    /// Pure delay between the middle of the WFS exposure and the DM update, in frames.
    double delay_frames = 2.0;
    /// Integrator gain.
    double gain = 0.5;
    /// The wavelength the sensor senses at, m.
    double wfs_wavelength_m = 700e-9;
};

/// Refractive index minus one of standard dry air (15 °C, 101 325 Pa, 450 ppm CO₂), Ciddor 1996, eq. 1.
inline double air_refractivity(double wavelength_m) {
    const double sigma2 = std::pow(1e-6 / wavelength_m, 2);  // (1/λ in µm)²
    return 1e-8 * (5792105.0 / (238.0185 - sigma2) + 167917.0 / (57.362 - sigma2));
}

/// The spatial power spectrum of the phase an AO loop leaves (see the header comment for the formulas), in rad²·m²
/// at the science wavelength, for frequencies in cycles per metre. Immutable; share it freely.
class AoResidualPsd {
public:
    /// The residual PSD behind `ao` through `atmosphere`, at `science_wavelength_m` on a pupil of `diameter_m`.
    AoResidualPsd(Atmosphere atmosphere, AoSystem ao, double diameter_m, double science_wavelength_m)
        : atmosphere_(std::move(atmosphere)), ao_(ao), diameter_m_(diameter_m), wavelength_m_(science_wavelength_m) {
        using detail::require;
        require(std::isfinite(atmosphere_.seeing_arcsec) && atmosphere_.seeing_arcsec > 0 && atmosphere_.seeing_arcsec < 100,
                "Atmosphere seeing_arcsec", "a seeing between 0 and 100 arcsec", atmosphere_.seeing_arcsec);
        require(std::isfinite(atmosphere_.outer_scale_m) && atmosphere_.outer_scale_m > 0, "Atmosphere outer_scale_m",
                "a positive outer scale in metres", atmosphere_.outer_scale_m);
        require(!atmosphere_.layers.empty() && atmosphere_.layers.size() <= 1000, "Atmosphere layers", "1 to 1000 layers",
                atmosphere_.layers.size());
        double total = 0;
        for (const auto& l : atmosphere_.layers) {
            require(std::isfinite(l.weight) && l.weight >= 0, "TurbulentLayer weight", "a non-negative weight", l.weight);
            require(std::isfinite(l.height_m) && l.height_m >= 0, "TurbulentLayer height_m", "a non-negative height", l.height_m);
            require(std::isfinite(l.wind_speed_m_s) && l.wind_speed_m_s >= 0 && l.wind_speed_m_s < 1000,
                    "TurbulentLayer wind_speed_m_s", "a wind speed from 0 to 1000 m/s", l.wind_speed_m_s);
            require(std::isfinite(l.wind_direction_rad), "TurbulentLayer wind_direction_rad", "a finite angle",
                    l.wind_direction_rad);
            total += l.weight;
        }
        require(total > 0, "Atmosphere layers", "layers whose weights sum to more than zero", total);
        for (auto& l : atmosphere_.layers) l.weight /= total;
        require(ao_.actuators_across >= 2 && ao_.actuators_across <= 10000, "AoSystem actuators_across",
                "2 to 10000 actuators across", ao_.actuators_across);
        require(std::isfinite(ao_.aliasing_factor) && ao_.aliasing_factor >= 0 && ao_.aliasing_factor <= 1,
                "AoSystem aliasing_factor", "a factor from 0 to 1", ao_.aliasing_factor);
        require(std::isfinite(ao_.loop_frequency_hz) && ao_.loop_frequency_hz > 0, "AoSystem loop_frequency_hz",
                "a positive loop rate in Hz", ao_.loop_frequency_hz);
        require(std::isfinite(ao_.delay_frames) && ao_.delay_frames >= 0 && ao_.delay_frames <= 100, "AoSystem delay_frames",
                "a delay of 0 to 100 frames", ao_.delay_frames);
        require(std::isfinite(ao_.gain) && ao_.gain > 0 && ao_.gain < 2, "AoSystem gain", "a loop gain between 0 and 2",
                ao_.gain);
        require(std::isfinite(ao_.wfs_wavelength_m) && ao_.wfs_wavelength_m > 200e-9 && ao_.wfs_wavelength_m < 20e-6,
                "AoSystem wfs_wavelength_m", "a wavelength from 0.2 to 20 µm", ao_.wfs_wavelength_m);
        require(std::isfinite(diameter_m) && diameter_m > 0, "AoResidualPsd diameter_m", "a positive diameter", diameter_m);
        require(std::isfinite(science_wavelength_m) && science_wavelength_m > 200e-9 && science_wavelength_m < 20e-6,
                "AoResidualPsd science_wavelength_m", "a wavelength from 0.2 to 20 µm", science_wavelength_m);
        r0_ = atmosphere_.r0_m(wavelength_m_);
        const double n_wfs = air_refractivity(ao_.wfs_wavelength_m), n_sci = air_refractivity(wavelength_m_);
        chromatic_ = std::pow((n_sci - n_wfs) / n_wfs, 2);
    }

    /// The atmosphere.
    [[nodiscard]] const Atmosphere& atmosphere() const { return atmosphere_; }
    /// The AO system.
    [[nodiscard]] const AoSystem& ao() const { return ao_; }
    /// The pupil's diameter, m.
    [[nodiscard]] double diameter_m() const { return diameter_m_; }
    /// The science wavelength, m.
    [[nodiscard]] double wavelength_m() const { return wavelength_m_; }
    /// Fried parameter at the science wavelength.
    [[nodiscard]] double r0_m() const { return r0_; }
    /// The DM's control frequency N/(2D), cycles per metre (N/2 λ/D on the sky).
    [[nodiscard]] double control_frequency() const { return 0.5 * ao_.actuators_across / diameter_m_; }
    /// Whether the loop controls frequency (f_x, f_y).
    [[nodiscard]] bool controlled(double fx, double fy) const {
        const double fc = control_frequency();
        return ao_.control_region == ControlRegion::square ? std::abs(fx) <= fc && std::abs(fy) <= fc : std::hypot(fx, fy) <= fc;
    }

    /// The uncorrected von Kármán phase PSD.
    [[nodiscard]] double turbulence(double fx, double fy) const {
        return 0.0229 * std::pow(r0_, -5.0 / 3.0) * std::pow(fx * fx + fy * fy + 1.0 / (atmosphere_.outer_scale_m * atmosphere_.outer_scale_m), -11.0 / 6.0);
    }
    /// Fitting error: the turbulence outside the controlled band.
    [[nodiscard]] double fitting(double fx, double fy) const { return controlled(fx, fy) ? 0.0 : turbulence(fx, fy); }
    /// Servo-lag: the turbulence the loop's delay and gain leave, per layer's wind.
    [[nodiscard]] double servo_lag(double fx, double fy) const {
        if (!controlled(fx, fy)) return 0.0;
        double rejected = 0;
        for (const auto& l : atmosphere_.layers) {
            const double nu = l.wind_speed_m_s * (fx * std::cos(l.wind_direction_rad) + fy * std::sin(l.wind_direction_rad));
            rejected += l.weight * rejection(nu);
        }
        return turbulence(fx, fy) * rejected;
    }
    /// Shack–Hartmann aliasing into the controlled band.
    [[nodiscard]] double aliasing(double fx, double fy) const {
        if (ao_.sensor != WavefrontSensor::shack_hartmann || !controlled(fx, fy) || (fx == 0 && fy == 0)) return 0.0;
        const double pitch = diameter_m_ / ao_.actuators_across, f2 = fx * fx + fy * fy;
        double sum = 0;
        for (int m = -alias_orders; m <= alias_orders; ++m)
            for (int n = -alias_orders; n <= alias_orders; ++n) {
                if (m == 0 && n == 0) continue;
                const double gx = fx - m / pitch, gy = fy - n / pitch;
                const double rx = m == 0 ? 1.0 : fx / gx, ry = n == 0 ? 1.0 : fy / gy;
                const double projection = (fx * gx + fy * gy) / f2;
                sum += projection * projection * rx * rx * ry * ry * turbulence(gx, gy);
            }
        return ao_.aliasing_factor * sum;
    }
    /// Chromatic error inside the controlled band: the turbulence times ((n_science − n_wfs)/n_wfs)², from the air's
    /// dispersion between the sensing and the science wavelengths.
    [[nodiscard]] double chromatic(double fx, double fy) const { return controlled(fx, fy) ? chromatic_ * turbulence(fx, fy) : 0.0; }
    /// The whole residual: fitting + servo-lag + aliasing + chromatic.
    [[nodiscard]] double operator()(double fx, double fy) const {
        if (!controlled(fx, fy)) return turbulence(fx, fy);
        return servo_lag(fx, fy) + aliasing(fx, fy) + chromatic(fx, fy);
    }

    /// |1/(1 + H(ν))|² of the loop at temporal frequency ν (Hz).
    [[nodiscard]] double rejection(double nu) const {
        if (nu == 0) return 0.0;
        const Complex z = std::polar(1.0, 2.0 * pi * nu / ao_.loop_frequency_hz);
        const Complex h = ao_.gain * std::pow(z, -ao_.delay_frames) / (1.0 - 1.0 / z);
        return std::norm(1.0 / (1.0 + h));
    }

    /// Aliases summed in each direction: the terms fall as |m|^(−11/3), so three orders leave < 0.5 % out.
    static constexpr int alias_orders = 3;

private:
    Atmosphere atmosphere_;
    AoSystem ao_;
    double diameter_m_;
    double wavelength_m_;
    double r0_ = 0;
    double chromatic_ = 0;
};

/// The variance (rad²) of a phase PSD over |f_x|, |f_y| ≤ `max_frequency` (cycles per metre), by the midpoint rule on
/// `samples` × `samples` cells; `psd` takes (f_x, f_y).
inline double psd_variance(const std::function<double(double, double)>& psd, double max_frequency, int samples = 2048) {
    detail::require(std::isfinite(max_frequency) && max_frequency > 0, "psd_variance max_frequency", "a positive frequency",
                    max_frequency);
    detail::require(samples >= 2 && samples <= 20000, "psd_variance samples", "2 to 20000 samples", samples);
    const double step = 2.0 * max_frequency / samples;
    double sum = 0;
#pragma omp parallel for reduction(+ : sum)
    for (int i = 0; i < samples; ++i) {
        const double fx = -max_frequency + (i + 0.5) * step;
        for (int j = 0; j < samples; ++j) sum += psd(fx, -max_frequency + (j + 0.5) * step);
    }
    return sum * step * step;
}

/// Random phase screens with a given PSD on a pupil grid, by Fourier synthesis: complex Gaussian amplitudes on a
/// frequency grid half as coarse as the array's inverse width (so a screen is not periodic over the array), up
/// to the array's Nyquist frequency, through the inverse MFT. The real and imaginary parts of one draw are two
/// independent screens. Screen k depends only on (seed, k): reproducible, whatever the thread count.
class PhaseScreens {
public:
    /// `psd(f_x, f_y)` in rad²·m² for frequencies in cycles per metre.
    PhaseScreens(const PupilGrid& grid, const std::function<double(double, double)>& psd, std::uint64_t seed = 1)
        : grid_(grid), frequencies_(2.0 * grid.size() / static_cast<double>(grid.pixels_across()), 2 * grid.size() + 1),
          to_pupil_(grid, frequencies_), seed_(seed) {
        // Frequencies in cycles per D: step du = 1/(2·array width); a sample sits on f = 0 and is left out
        // (a screen's piston does not matter).
        const double du = frequencies_.pixel_size(), dx = grid.pixel_size(), d = grid.diameter_m();
        const Image fx = frequencies_.x(), fy = frequencies_.y();
        amplitude_.resize(fx.rows(), fx.cols());
        double variance = 0;
        for (Eigen::Index c = 0; c < fx.cols(); ++c)
            for (Eigen::Index r = 0; r < fx.rows(); ++r) {
                const double value = (fx(r, c) == 0 && fy(r, c) == 0) ? 0.0 : psd(fx(r, c) / d, fy(r, c) / d);
                detail::require(std::isfinite(value) && value >= 0, "PhaseScreens psd", "finite non-negative values", value);
                // rad² per cell of (du/D)² m⁻²; the MFT's inverse multiplies by dx·du.
                const double cell = value * std::pow(du / d, 2);
                variance += cell;
                amplitude_(r, c) = std::sqrt(cell) / (dx * du);
            }
        variance_ = variance;
    }

    /// The pupil grid the screens are drawn on.
    [[nodiscard]] const PupilGrid& grid() const { return grid_; }
    /// The variance every screen has in expectation (rad²): the PSD summed over the synthesis grid.
    [[nodiscard]] double variance() const { return variance_; }
    /// Screen `index` (radians).
    [[nodiscard]] Image screen(std::uint64_t index) const {
        const Field pair = draw(index / 2);
        return index % 2 == 0 ? Image(pair.real()) : Image(pair.imag());
    }
    /// Screens 2k (real part) and 2k + 1 (imaginary part) in one complex array.
    [[nodiscard]] Field draw(std::uint64_t k) const {
        std::mt19937_64 engine = detail::seeded_engine(seed_, k, {0x5c7e3u});
        std::normal_distribution<double> normal(0.0, 1.0);
        Field spectrum(amplitude_.rows(), amplitude_.cols());
        for (Eigen::Index i = 0; i < spectrum.size(); ++i) {
            const double a = normal(engine), b = normal(engine);
            spectrum(i) = Complex(a, b) * amplitude_(i);
        }
        return to_pupil_.inverse(spectrum);
    }

private:
    PupilGrid grid_;
    FocalGrid frequencies_;
    Mft to_pupil_;
    Image amplitude_;
    std::uint64_t seed_;
    double variance_ = 0;
};

/// The mean normalised intensity over `screens` screens (0 … screens − 1) of `model` seen through the AO
/// residuals, for each command: long exposures with the same screens for every command. Both cores share the
/// screens; the sum is taken in a fixed order, so the result does not depend on the thread count.
template <Coronagraph C>
std::vector<Image> long_exposures(const OpticalModel<C>& model, const std::vector<Vector>& commands, const PhaseScreens& residuals,
                                  int screens) {
    detail::require(!commands.empty(), "long_exposures commands", "at least one DM command");
    detail::require(screens >= 1 && screens <= 10000000, "long_exposures screens", "1 to 10 000 000 screens", screens);
    detail::require(residuals.grid() == model.pupil_grid(), "long_exposures residuals", "screens on the model's pupil grid");
    std::vector<Field> entrance;
    for (const Vector& command : commands) {
        detail::require_count<Eigen::Index>(command.size(), model.actuator_count(), "long_exposures command", "heights (one per actuator)");
        detail::require(command.allFinite(), "long_exposures command", "finite heights");
        entrance.push_back(model.entrance_field(command));
    }
    const FocalGrid& focal = model.focal_grid();
    constexpr int block = 8;  // screens per partial sum
    const int blocks = (screens + block - 1) / block;
    std::vector<std::vector<Image>> partial(static_cast<std::size_t>(blocks));
#pragma omp parallel for schedule(dynamic)
    for (int b = 0; b < blocks; ++b) {
        auto& sums = partial[static_cast<std::size_t>(b)];
        sums.assign(commands.size(), Image::Zero(focal.rows(), focal.cols()));
        for (int s = b * block; s < std::min(screens, (b + 1) * block); s += 2) {
            const Field pair = residuals.draw(static_cast<std::uint64_t>(s) / 2);
            for (int half = 0; half < 2 && s + half < screens; ++half) {
                const Image phase = half == 0 ? Image(pair.real()) : Image(pair.imag());
                const Field phase_factor = (Complex(0.0, 1.0) * phase.template cast<Complex>()).exp();
                for (std::size_t c = 0; c < commands.size(); ++c)
                    sums[c] += (model.coronagraph().detector_field(entrance[c] * phase_factor) * model.field_scale()).abs2();
            }
        }
    }
    std::vector<Image> mean(commands.size(), Image::Zero(focal.rows(), focal.cols()));
    for (const auto& sums : partial)
        for (std::size_t c = 0; c < commands.size(); ++c) mean[c] += sums[c];
    for (auto& m : mean) m /= screens;
    return mean;
}

/// The AO halo an AO residual PSD makes on `model`'s detector in the small-phase regime: Φ(α/λ) times
/// Σ(P·L)²·dA / (Σ P·L·dA)² (P the entrance amplitude, L the Lyot stop), in normalised intensity. Φ alone, not
/// convolved with the telescope's PSF: where Φ falls steeply away from the star the PSF's wings carry light
/// outwards, and behind SAXO with 0.5" seeing this reads 5–12 % below the long exposure at 3–15 λ/D.
template <Coronagraph C>
Image ao_halo(const OpticalModel<C>& model, const std::function<double(double, double)>& psd) {
    const PupilGrid& grid = model.pupil_grid();
    const double d = grid.diameter_m(), area = std::pow(grid.pixel_size() * d, 2);
    const Image pl = model.entrance_amplitude() * model.coronagraph().lyot_stop();
    const double weight = pl.square().sum() * area / std::pow(pl.sum() * area, 2);
    const FocalGrid& focal = model.focal_grid();
    const Image x = focal.x(), y = focal.y();
    Image halo(x.rows(), x.cols());
    for (Eigen::Index i = 0; i < halo.size(); ++i) halo(i) = psd(x(i) / d, y(i) / d) * weight;
    return halo;
}

namespace sphere {

/// The paper's simulated atmosphere: 0.85" seeing, 3 m/s wind, layers at 0, 1 and 10 km. The paper gives no
/// weights, directions or outer scale: equal weights, winds 0°, 120° and 240° and a 25 m outer scale are
/// this preset's assumptions; set your own profile.
inline Atmosphere paper_atmosphere() {
    Atmosphere a;
    a.seeing_arcsec = 0.85;
    a.outer_scale_m = 25.0;
    a.layers = {{1.0 / 3, 0.0, 3.0, 0.0}, {1.0 / 3, 1000.0, 3.0, 2.0 * pi / 3}, {1.0 / 3, 10000.0, 3.0, 4.0 * pi / 3}};
    return a;
}

/// SAXO: 40 × 40 Shack–Hartmann at 1.38 kHz behind a spatial filter. The delay (2 frames), gain (0.5), WFS
/// wavelength (0.7 µm, the visible WFS) and the filter's aliasing factor are this preset's assumptions; 0.1 is
/// the order of the reduction Poyneer & Macintosh (2004) find for a filter about λ/d wide. With the factor at 1
/// the halo is 4× (at 5 λ/D) to 10× (at 16 λ/D) higher: set your measured value.
inline AoSystem saxo() {
    return {.actuators_across = 40, .control_region = ControlRegion::square, .sensor = WavefrontSensor::shack_hartmann,
            .aliasing_factor = 0.1, .loop_frequency_hz = 1380.0, .delay_frames = 2.0, .gain = 0.5, .wfs_wavelength_m = 700e-9};
}

/// SAXO+: a second stage with a pyramid WFS in the infrared (no aliasing) at 2.5 kHz, on the same control
/// radius. The delay (2 frames), gain (0.5) and WFS wavelength (1.25 µm) are this preset's assumptions.
inline AoSystem saxo_plus() {
    return {.actuators_across = 40, .control_region = ControlRegion::square, .sensor = WavefrontSensor::pyramid,
            .aliasing_factor = 0.0, .loop_frequency_hz = 2500.0, .delay_frames = 2.0, .gain = 0.5, .wfs_wavelength_m = 1250e-9};
}

}  // namespace sphere

}  // namespace darkhole
