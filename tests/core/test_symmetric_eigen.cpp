#include <doctest/doctest.h>

#include <Eigen/Eigenvalues>

#include "darkhole/core/symmetric_eigen.hpp"
#include "test_support.hpp"

using namespace darkhole;

TEST_CASE("the Gram matrix and its LAPACK eigen-decomposition agree with Eigen's own, and rebuild the matrix") {
    // a rank-deficient Gram matrix, as EFC's is when pixels are fewer than actuators
    const Eigen::MatrixXd a = Eigen::MatrixXd::Random(60, 90);
    const Eigen::MatrixXd gram = detail::gram_lower(a);
    const Eigen::MatrixXd full = a.transpose() * a;
    CHECK((gram.triangularView<Eigen::Lower>().toDenseMatrix() - full.triangularView<Eigen::Lower>().toDenseMatrix()).norm() <
          1e-13 * full.norm());

    const detail::SymmetricEigen e = detail::symmetric_eigen(gram);
    const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> reference(full);
    CHECK((e.values - reference.eigenvalues()).norm() < 1e-12 * full.norm());
    CHECK(std::is_sorted(e.values.begin(), e.values.end()));
    CHECK((e.vectors.transpose() * e.vectors - Eigen::MatrixXd::Identity(90, 90)).norm() < 1e-12);
    CHECK((e.vectors * e.values.asDiagonal() * e.vectors.transpose() - full).norm() < 1e-12 * full.norm());
    // 30 of the 90 eigenvalues vanish: a 60-row matrix has rank 60
    CHECK((e.values.head(30).array().abs() < 1e-12 * full.norm()).all());
    CHECK(e.values(30) > 1e-3);
}

TEST_CASE("symmetric_eigen refuses a matrix that is not square") {
    CHECK_THROWS_WITH_AS(static_cast<void>(detail::symmetric_eigen(Eigen::MatrixXd::Zero(3, 4))),
                         doctest::Contains("symmetric_eigen matrix"), Error);
    CHECK_THROWS_WITH_AS(static_cast<void>(detail::symmetric_eigen(Eigen::MatrixXd())), doctest::Contains("non-empty square"), Error);
}
