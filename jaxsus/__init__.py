"""jaxsus: differentiable quarter-car and half-car active-suspension simulation on Bekker soil.

Importing jaxsus changes no global state: not JAX's precision, not `XLA_FLAGS`.
Every function follows its inputs' dtype. The physics is checked in float64, which
JAX leaves off by default: call `jaxsus.configure()` first (float64, one XLA CPU
device per core, one faster XLA CPU option; the `jaxsus` CLI does this), or just
`jax.config.update("jax_enable_x64", True)`. Without float64 every run is float32,
and a float64 numpy road is converted with one warning.
"""

from ._validate import JaxsusError as JaxsusError
from ._params import G as G, Tire as Tire
from .vehicles import (AbstractVehicle as AbstractVehicle, EndStop as EndStop,
                       Convoy as Convoy, HalfCar as HalfCar, QuarterCar as QuarterCar,
                       Vehicle as Vehicle)
from ._actuator import Actuator as Actuator
from ._soil import (
    AbstractTerrain as AbstractTerrain,
    DEFAULT_SOIL as DEFAULT_SOIL,
    Rigid as Rigid,
    Soil as Soil,
    get_soil as get_soil,
    load_soil as load_soil,
    sinkage as sinkage,
    soil_description as soil_description,
    soil_names as soil_names,
    soil_stiffness as soil_stiffness,
    wheel_coefficient as wheel_coefficient,
)
from .contacts import (
    AbstractContact as AbstractContact,
    ExactContact as ExactContact,
    RigidContact as RigidContact,
    RutContact as RutContact,
    SoilSignals as SoilSignals,
    UnitDelayContact as UnitDelayContact,
    contact as contact,
    rigid_contact as rigid_contact,
    soft_contact as soft_contact,
    static_sinkage as static_sinkage,
    static_soil_stiffness as static_soil_stiffness,
    unit_delay_contact as unit_delay_contact,
)
from . import rut_soil as rut_soil  # soil with memory: the column law, window, contact solve
from .rut_soil import (
    RutSoil as RutSoil,
    RutTerrain as RutTerrain,
    default_substeps as default_substeps,
    column_calibration as column_calibration,
    column_modulus as column_modulus,
)
from . import multipass as multipass  # the steady soil bin and the multi-pass study
from .multipass import (
    MultipassResult as MultipassResult,
    PassResult as PassResult,
    SoilBin as SoilBin,
    equivalent_soil as equivalent_soil,
    multipass_json as multipass_json,
    multipass_table as multipass_table,
    plot_multipass as plot_multipass,
    soil_bin as soil_bin,
    soil_bin_at_loads as soil_bin_at_loads,
    steady_sinkage as steady_sinkage,
    steady_window as steady_window,
    write_equivalent_soils as write_equivalent_soils,
)
from ._road import (
    DEFAULT_F_MIN as DEFAULT_F_MIN,
    DEFAULT_ROAD_CLASS as DEFAULT_ROAD_CLASS,
    DEFAULT_SPEED as DEFAULT_SPEED,
    GAINS as GAINS,
    ISO_CLASSES as ISO_CLASSES,
    Road as Road,
    generate_roads as generate_roads,
    iso_road as iso_road,
    load_roads as load_roads,
    n_steps_for as n_steps_for,
    save_roads as save_roads,
    RoadStream as RoadStream,
    road_segment as road_segment,
    road_stream as road_stream,
    road_stream_next as road_stream_next,
)
from .controllers import (
    AbstractController as AbstractController,
    AbstractMemorylessController as AbstractMemorylessController,
    CONTROLLERS as CONTROLLERS,
    CoupledPreview as CoupledPreview,
    CoupledPreviewDesign as CoupledPreviewDesign,
    DEFAULT_C_SKY as DEFAULT_C_SKY,
    Deviation as Deviation,
    LQR as LQR,
    LQRDesign as LQRDesign,
    MLP as MLP,
    ModalVIC as ModalVIC,
    PAPER_WEIGHTS as PAPER_WEIGHTS,
    Passive as Passive,
    Preview as Preview,
    PreviewDesign as PreviewDesign,
    Skyhook as Skyhook,
    VIC as VIC,
    half_car_preview_lqr as half_car_preview_lqr,
    half_car_state_space as half_car_state_space,
    lqr_design as lqr_design,
    preview_lqr as preview_lqr,
    rigid_state_space as rigid_state_space,
    wheelbase_preview as wheelbase_preview,
)
from ._riccati import RiccatiError as RiccatiError, solve_care as solve_care
from ._metrics import (CORE_METRICS as CORE_METRICS, METRIC_NAMES as METRIC_NAMES,
                       METRIC_UNITS as METRIC_UNITS, HALF_CAR_METRICS as HALF_CAR_METRICS,
                       HALF_CAR_UNITS as HALF_CAR_UNITS, RUT_METRICS as RUT_METRICS,
                       RUT_UNITS as RUT_UNITS,
                       metric_names_for as metric_names_for)
from ._metrics import Metrics as Metrics, RutMetrics as RutMetrics
from ._comfort import (
    COMFORT_BANDS as COMFORT_BANDS,
    ComfortMetrics as ComfortMetrics,
    comfort_band as comfort_band,
    weighted_metrics as weighted_metrics,
    wk_filter as wk_filter,
    wk_gain as wk_gain,
    wk_response as wk_response,
    wk_sos as wk_sos,
)
from ._model import (
    CONTACT_MODES as CONTACT_MODES,
    DEFAULT_DT as DEFAULT_DT,
    TERRAINS as TERRAINS,
    Model as Model,
)
from ._step import (
    Observation as Observation,
    State as State,
    init_state as init_state,
    step as step,
)
from ._simulate import SimResult as SimResult, simulate as simulate
from ._sharding import road_mesh as road_mesh, shard_roads as shard_roads
from ._process import (
    available_cpus as available_cpus,
    configure as configure,
    use_host_devices as use_host_devices,
    use_xla_options as use_xla_options,
)
from ._batches import (
    DEFAULT_BATCH_SIZE as DEFAULT_BATCH_SIZE,
    simulate_batches as simulate_batches,
)
from . import identification as identification
from .identification import (
    DEFAULT_BEVAMETER_NOISE as DEFAULT_BEVAMETER_NOISE,
    DEFAULT_PLATE_RADII as DEFAULT_PLATE_RADII,
    IDENTIFY_METHODS as IDENTIFY_METHODS,
    PLATE_TEST_COLUMNS as PLATE_TEST_COLUMNS,
    BevameterNoise as BevameterNoise,
    Identification as Identification,
    PlateTest as PlateTest,
    bootstrap_ci as bootstrap_ci,
    fit_nls as fit_nls,
    fit_ols as fit_ols,
    fit_wls as fit_wls,
    format_table1 as format_table1,
    identify as identify,
    identify_many as identify_many,
    plate_identifiability as plate_identifiability,
    plot_identification as plot_identification,
    read_plate_test as read_plate_test,
    synthetic_plate_test as synthetic_plate_test,
    write_plate_test as write_plate_test,
)
from . import tuning as tuning
from . import frf as frf  # the frequency response (linearisation and simulated H1)
from .frf import Linearisation as Linearisation, linearise as linearise
from . import sweep as sweep  # the module; the function is sweep.sweep
from .sweep import SWEEP_PARAMS as SWEEP_PARAMS, SweepResult as SweepResult
from . import montecarlo as montecarlo  # the module; the function is montecarlo.montecarlo
from .montecarlo import MonteCarloResult as MonteCarloResult
from ._version import __version__ as __version__
