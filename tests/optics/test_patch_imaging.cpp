#include <doctest/doctest.h>

#include <random>

#include "darkhole/optics/patch_imaging.hpp"
#include "sphere_fixture.hpp"

using namespace darkhole;

namespace {

/// A random complex patch of `rows` × `cols` at `row0`, `col0`.
FieldPatch random_patch(int row0, int col0, int rows, int cols, unsigned seed) {
    std::mt19937 rng(seed);
    std::normal_distribution<double> g;
    FieldPatch p{row0, col0, Field(rows, cols)};
    for (Eigen::Index i = 0; i < p.values.size(); ++i) p.values(i) = Complex(g(rng), g(rng));
    return p;
}

/// The whole propagation of the patch, zero elsewhere, at the region's pixels: the independent reference.
template <class C>
ComplexVector whole_propagation(const C& coronagraph, const FieldPatch& p, const Region& region) {
    const int n = coronagraph.pupil_grid().size();
    Field x = Field::Zero(n, n);
    x.block(p.row0, p.col0, p.values.rows(), p.values.cols()) = p.values;
    const Field e = coronagraph.detector_field(x);
    ComplexVector v(region.count());
    const auto indices = region.indices();
    for (std::size_t i = 0; i < indices.size(); ++i) v(static_cast<Eigen::Index>(i)) = e(indices[i]);
    return v;
}

template <class C>
void check_policy(const C& coronagraph, const Region& region) {
    const PatchImaging<C> imaging(coronagraph, region);
    const int n = coronagraph.pupil_grid().size();
    const FieldPatch patch = random_patch(n / 3, n / 2, n / 6, n / 5, 3);
    const ComplexVector reference = whole_propagation(coronagraph, patch, region);
    const ComplexVector fast = imaging.field(patch);
    CHECK((fast - reference).norm() / reference.norm() < 1e-10);

    // the adjoint: the whole adjoint propagation of the region's values, read on the patch
    std::mt19937 rng(5);
    std::normal_distribution<double> g;
    ComplexVector values(region.count());
    for (Eigen::Index i = 0; i < values.size(); ++i) values(i) = Complex(g(rng), g(rng));
    Field detector = Field::Zero(coronagraph.focal_grid().rows(), coronagraph.focal_grid().cols());
    const auto indices = region.indices();
    for (std::size_t i = 0; i < indices.size(); ++i) detector(indices[i]) = values(static_cast<Eigen::Index>(i));
    const Field whole = coronagraph.detector_field_adjoint(detector);
    const Field expected = whole.block(patch.row0, patch.col0, patch.values.rows(), patch.values.cols());
    const Field adjoint = imaging.field_adjoint(values, patch.row0, patch.col0, patch.values.rows(), patch.values.cols());
    CHECK((adjoint - expected).matrix().norm() / expected.matrix().norm() < 1e-10);
    // and ⟨field(x), g⟩ = ⟨x, adjoint(g)⟩
    const Complex lhs = values.dot(fast);
    const Complex rhs = Eigen::Map<const ComplexVector>(adjoint.data(), adjoint.size()).dot(Eigen::Map<const ComplexVector>(patch.values.data(), patch.values.size()));
    CHECK(std::abs(lhs - rhs) < 1e-10 * std::abs(lhs));
}

}  // namespace

TEST_CASE("a patch's field and its adjoint equal the whole propagations, for each policy with a closed form") {
    const auto bench = test::small_sphere(sphere::Source::on_sky, 64);
    const auto aplc = bench.aplc_model();
    // a region that is not a box (the half dark hole) and the whole detector
    for (const Region& region : {test::small_half_dark_hole(bench.detector), Region(bench.detector, BoolMap::Constant(bench.detector.rows(), bench.detector.cols(), true))}) {
        check_policy(aplc.coronagraph(), region);
        const Image amplitude = bench.pupil * bench.apodizer;
        check_policy(PerfectCoronagraph(bench.pupil_grid, bench.detector, amplitude, bench.lyot_stop), region);
        check_policy(NoCoronagraph(bench.pupil_grid, bench.detector, bench.lyot_stop), region);
    }
}

TEST_CASE("patch imaging refuses a region on another grid") {
    const auto bench = test::small_sphere(sphere::Source::internal, 64);
    const auto other = test::small_sphere(sphere::Source::internal, 64, 32);
    CHECK_THROWS_WITH_AS(PatchImaging<LyotCoronagraph>(bench.aplc_model().coronagraph(), test::small_half_dark_hole(other.detector)),
                         doctest::Contains("PatchImaging region"), darkhole::Error);
}
