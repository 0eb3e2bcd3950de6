// The record and flag tables: every entry well formed and distinct, the accessors reading the
// members they claim to, and the flag bits unique, single and on the owner's side of bit 16.
#include <gtest/gtest.h>
#include <lensmc/flags.hpp>
#include <lensmc/measure.hpp>
#include <lensmc/measurement_record.hpp>

#include <cmath>
#include <cstring>
#include <set>
#include <string>

namespace {

using lensmc::FieldKind;
using lensmc::FieldOwner;
using lensmc::kFlagTable;
using lensmc::kMeasurementRecord;
using lensmc::ObjectMeasurement;
using lensmc::RecordField;

const RecordField& by_column(const char* column) {
  for (const RecordField& f : kMeasurementRecord)
    if (std::strcmp(f.column, column) == 0) return f;
  throw std::runtime_error(std::string("no column ") + column);
}

TEST(FlagTable, BitsAreUniqueSingleBitsOnTheOwnersSide) {
  std::set<std::uint32_t> bits;
  std::set<std::string> names;
  for (const lensmc::FlagSpec& f : kFlagTable) {
    SCOPED_TRACE(f.name);
    EXPECT_NE(f.bit, 0u);
    EXPECT_EQ(f.bit & (f.bit - 1), 0u) << "more than one bit";
    EXPECT_TRUE(bits.insert(f.bit).second) << "bit used twice";
    EXPECT_GT(std::strlen(f.name), 0u);
    EXPECT_TRUE(names.insert(f.name).second) << "name used twice";
    EXPECT_GT(std::strlen(f.description), 0u);
    if (f.owner == lensmc::FlagOwner::engine)
      EXPECT_LT(f.bit, lensmc::kFirstPipelineFlag);
    else
      EXPECT_GE(f.bit, lensmc::kFirstPipelineFlag);
  }
}

TEST(FlagTable, ListsEveryEngineFlagTheEngineCanSet) {
  // The engine's flags are bits 0..9 today; a new enumerator without a table entry fails here
  // as soon as it is used in this list.
  const std::uint32_t engine[] = {
      lensmc::kFlagNoData,        lensmc::kFlagOptimiserFailed, lensmc::kFlagSamplerFailed,
      lensmc::kFlagLowAcceptance, lensmc::kFlagBadFit,          lensmc::kFlagNoBackground,
      lensmc::kFlagAtPriorBound,  lensmc::kFlagBulgeModeSwapped, lensmc::kFlagNonFinite,
      lensmc::kFlagNoCovariance};
  for (std::uint32_t bit : engine) {
    int found = 0;
    for (const lensmc::FlagSpec& f : kFlagTable)
      found += f.bit == bit && f.owner == lensmc::FlagOwner::engine;
    EXPECT_EQ(found, 1) << "bit " << bit;
  }
  // Today's pipeline flags keep their bits (catalogues already on disk use them).
  EXPECT_EQ(lensmc::kFlagOffImage, 1u << 16);
  EXPECT_EQ(lensmc::kFlagNoFlux, 1u << 20);
}

TEST(MeasurementRecord, EntriesAreDistinctAndComplete) {
  std::set<std::string> keys, columns;
  const std::set<std::string> dtypes = {"f8", "i8", "i4", "u8", "u4"};
  for (const RecordField& f : kMeasurementRecord) {
    const std::string name = std::string(f.key) + "/" + f.column;
    SCOPED_TRACE(name);
    EXPECT_TRUE(f.key[0] != '\0' || f.column[0] != '\0') << "neither key nor column";
    if (f.key[0]) EXPECT_TRUE(keys.insert(f.key).second) << "key used twice";
    if (f.column[0]) EXPECT_TRUE(columns.insert(f.column).second) << "column used twice";
    EXPECT_TRUE(dtypes.count(f.dtype)) << f.dtype;
    EXPECT_GT(std::strlen(f.description), 0u);
    if (f.owner == FieldOwner::pipeline) {
      // The pipeline fills these: no key in the engine's dict, nothing to read.
      EXPECT_EQ(f.key[0], '\0');
      EXPECT_NE(f.column[0], '\0');
      EXPECT_EQ(f.real, nullptr);
      EXPECT_EQ(f.integer, nullptr);
      EXPECT_NE(f.kind, FieldKind::structured);
      continue;
    }
    EXPECT_NE(f.key[0], '\0') << "engine fields need a key";
    switch (f.kind) {
      case FieldKind::real:
        EXPECT_NE(f.real, nullptr);
        EXPECT_EQ(f.integer, nullptr);
        EXPECT_STREQ(f.dtype, "f8");
        break;
      case FieldKind::integer:
        EXPECT_NE(f.integer, nullptr);
        EXPECT_EQ(f.real, nullptr);
        EXPECT_NE(f.dtype[0], 'f');
        break;
      case FieldKind::structured:
        // Read by name by each consumer; not a catalogue column of its own.
        EXPECT_EQ(f.real, nullptr);
        EXPECT_EQ(f.integer, nullptr);
        EXPECT_EQ(f.column[0], '\0');
        break;
    }
  }
  EXPECT_TRUE(columns.count("FIT_FLAGS"));
  EXPECT_TRUE(keys.count("flags"));
}

TEST(MeasurementRecord, AccessorsReadTheirMembers) {
  ObjectMeasurement m;
  m.e1 = 0.1;
  m.e_covariance << 4.0, 0.5, 0.5, 9.0;
  m.chi2 = 30.0;
  m.dof = 12;
  m.chi2_background = 10.0;
  m.dof_background = 0;  // no background: the reduced value is NaN, not inf
  m.autocorrelation_time = Eigen::VectorXd::LinSpaced(5, 1.0, 5.0);
  m.map[ObjectMeasurement::kMapE1] = -0.2;
  m.map[ObjectMeasurement::kMapE2] = 0.3;
  m.map[ObjectMeasurement::kMapRe] = 0.7;
  m.likelihood_calls = 1234;
  m.flags = lensmc::kFlagBadFit;

  EXPECT_EQ(by_column("G1").real(m), 0.1);
  EXPECT_EQ(by_column("E1_VAR").real(m), 4.0);
  EXPECT_EQ(by_column("E2_VAR").real(m), 9.0);
  EXPECT_EQ(by_column("E1E2_COVAR").real(m), 0.5);
  EXPECT_EQ(by_column("CHI2").real(m), 30.0 / 12);
  EXPECT_TRUE(std::isnan(by_column("CHI2_BKG").real(m)));
  EXPECT_EQ(by_column("TAU_E1").real(m), 1.0);
  EXPECT_EQ(by_column("TAU_E2").real(m), 2.0);
  EXPECT_TRUE(std::isnan(by_column("ESS_E1").real(m))) << "not sampled: NaN";
  EXPECT_EQ(by_column("G1_MAP").real(m), -0.2);
  EXPECT_EQ(by_column("G2_MAP").real(m), 0.3);
  EXPECT_EQ(by_column("RE_MAP").real(m), 0.7);
  EXPECT_EQ(by_column("LIKELIHOOD_CALLS").integer(m), 1234);
  EXPECT_EQ(by_column("DOF").integer(m), 12);
  EXPECT_EQ(by_column("SHEAR_WEIGHT").real(ObjectMeasurement{}), 0.0)
      << "an unmeasured object has zero weight";
}

}  // namespace
