# Damaged logs and mappings the fuzz suite (tests/data/test_importer_fuzz.py) found nastiest,
# replayed by tests/data/test_importer_corpus.py. Each case imports `log` (default base.csv)
# through `mapping` (default mapping.yaml), at `rate_hz` if given, and expects `error` (a
# flexid.errors class whose message holds `says` and names the file at fault) or `warns` (a
# SortieWarning holding `says`, and a sane import). `was` records what happened before the fix.

first_row_one_field_too_many.csv:
  error: SortieFileError
  says: "cannot be read as csv: Length of header or names does not match length of data"
  was: the first column became pandas' index and every mapped column was read one to the right, silently
stray_field_mid_row.csv:
  error: SortieFileError
  says: "Expected 14 fields in line 5, saw 15"
  was: with usecols pandas skips the field count check; the row was read shifted, silently
last_line_cut_mid_value.csv:
  warns: "the last line has no line end"
  was: the last row's last value, cut from 12.5618 to 12.56, imported without a word
inf_cell.csv:
  error: SortieFileError
  says: "column 'src_altitude_m' row 4: inf is not a finite number"
  was: imported, an inf in the sortie
rad_value_overflowing_degrees.csv:
  error: SortieFileError
  says: "channel 'phi_deg': 1.7976931348623157e+308 rad in column 'src_phi_deg' overflows its conversion to deg"
  was: imported, an inf in the sortie
clock_before_zero.csv:
  error: SortieFileError
  says: "outside the 0 to 2^63 ns (292 years) that a sortie file's clock holds"
  was: imported with a negative start_time_ns; import_to_file then raised struct.error (argument out of range)
mapped_column_twice.csv:
  error: SortieFileError
  says: "column 'src_alpha_deg' appears 2 times in the header"
  was: the first of the two read, silently
too_large_to_interpolate.csv:
  rate_hz: 20.0
  error: SortieFileError
  says: "cannot resample: channel 'airspeed_mps' holds values up to 9.25e+307, too large to interpolate"
  was: imported, the interpolation's overflow an -inf in the sortie
footer_names_a_lost_column.parquet:
  error: SortieFileError
  says: "but the data read hold no such column"
  was: KeyError "['time_us'] not in index"
header_only.csv:
  error: SortieFileError
  says: "has 0 row(s); a sortie needs at least two samples"
empty.csv:
  error: SortieFileError
  says: "cannot be read as csv: No columns to parse from file"
latin1_byte.csv:
  error: SortieFileError
  says: "cannot be read as csv: 'utf-8' codec can't decode byte 0xe9"
repeated_timestamp.csv:
  error: SortieFileError
  says: "line 7 (1700000000200000) repeats the previous timestamp"
backwards_timestamp.csv:
  error: SortieFileError
  says: "line 7 (1700000000199990) goes back in time"
garbage_timestamp.csv:
  error: SortieFileError
  says: "column 'time_us' row 5: '17e14x' is not a number"
rate_of_a_terahertz:
  log: base.csv
  rate_hz: 1.0e+12
  error: SortieFileError
  says: "cannot resample: 1e+12 Hz puts 3.5e+11 grid points on the log's 8 rows (at most 100 per row)"
  was: MemoryError (8.37 TiB for the grid)
sortie_id_with_slash.yaml:
  error: ConfigError
  says: "sortie_id '../outside' cannot name a file <sortie_id>.mcap"
  was: import_to_file raised ValueError (Invalid name '../outside.mcap')
sortie_id_with_nul.yaml:
  error: ConfigError
  says: "cannot name a file <sortie_id>.mcap"
  was: import_to_file raised ValueError (embedded null byte)
scale_nan.yaml:
  error: ConfigError
  says: "'channels.altitude_m.scale' must be a finite number, got nan"
  was: every altitude row NaN, refused as "looks sampled slower than the log; pass --rate"
offset_inf.yaml:
  error: ConfigError
  says: "'channels.altitude_m.offset' must be a finite number, got inf"
not_a_mapping.yaml:
  error: ConfigError
  says: "expected a mapping with 'time' and 'channels' at the top level"
python_tag.yaml:
  error: ConfigError
  says: "not valid YAML"
dangling_interpolation.yaml:
  error: ConfigError
  says: "nothing"
unit_a_number.yaml:
  error: ConfigError
  says: "channel 'q_dps': unknown unit '3'"
channel_a_list.yaml:
  error: ConfigError
  says: "'channels.q_dps' must be a mapping"
  was: a message naming no key (Cannot merge DictConfig with ListConfig)
