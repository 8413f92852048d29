# A robot's local sensor window over all importance density fields (IDFs).
std_msgs/Header header        # stamp = observation time; frame_id = world frame
uint64 run_id                 # run identity drawn by the launcher, announced on /world/info; other ids are dropped
string robot                  # robot namespace, e.g. robot_3
uint32 step                   # simulation/control step index
int32 origin_col_px           # window origin column in world pixels (may be negative)
int32 origin_row_px           # window origin row in world pixels (may be negative)
float32 resolution_m_per_px   # map resolution [m/px]
uint16 width_px               # window width [px]
uint16 height_px              # window height [px]
uint16 num_fields             # number of fields M
float32[] values              # field importance (unitless), row-major, field-major: num_fields*height_px*width_px; 0 outside the world
uint8[] inside_world          # mask, height_px*width_px, row-major: 1 where the pixel is inside the world, else 0
