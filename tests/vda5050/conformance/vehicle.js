#!/usr/bin/env node
/*
 * A VDA 5050 vehicle for fleetbid's conformance tests, built on the independent vda-5050-lib
 * package (its AgvController does the vehicle-side protocol: order acceptance and rejection,
 * node and edge processing, instant actions, state and visualization, connection with last
 * will; its VirtualAgvAdapter drives in simulated time). Nothing of fleetbid is used here.
 *
 *   node vehicle.js --serial S [--manufacturer M] [--broker mqtt://127.0.0.1:1883]
 *        [--interface uagv] [--vda-version 2.0.0|2.1.0] [--map-id MAP] [--x X --y Y]
 *        [--last-node NODE] [--speed M_PER_S] [--action-seconds S] [--state-interval-ms MS]
 *        [--deviation-default M] [--arrive-offset M] [--reject-orders] [--no-load-actions]
 *        [--keep-validation-error] [--accept-delay-ms MS] [--late-subscribe-ms MS]
 *        [--offline-ms MS] [--series NAME]
 *
 * Test hooks (signals, so the vehicle's MQTT traffic stays what the library makes of it):
 *   SIGUSR1  drop the network (the broker sends the last will CONNECTIONBROKEN) for
 *            --offline-ms, keep driving meanwhile, reconnect and announce ONLINE again;
 *   SIGUSR2  reboot the vehicle's control: the order is forgotten (orderId ""), the MQTT
 *            connection stays;
 *   SIGTERM / SIGINT  orderly stop (OFFLINE, retained).
 *
 * vda-5050-lib announces ONLINE first and subscribes to order and instantActions after (one
 * SUBACK later); what a master sends at once on ONLINE may be lost. --late-subscribe-ms widens
 * that window, to make the case reproducible.
 *
 * Where this vehicle adapts the library (to the official schemas, or to fleetbid's orders):
 *   - the node deviation range is read from the official key `allowedDeviationXY` (VDA 5050
 *     2.0.0 bug-fix schemas and 2.1.0; the library reads `allowedDeviationXy`); a node
 *     without it gets --deviation-default (tight);
 *   - pick and drop take a `loadId` parameter (the library's own template wants stationType
 *     and loadType) and last --action-seconds;
 *   - the library reads an instantActions message's list as `instantActions` (its VDA 5050
 *     draft); the official 2.0.0 and 2.1.0 schemas call it `actions`, which is what arrives,
 *     so the list is handed to the library under its name too;
 *   - the library copies an order node's nodePosition into nodeStates as it is; a 2.1 vehicle
 *     reports x, y, theta and mapId only (the 2.1.0 state schema);
 *   - the library knows VDA 5050 1.1 and 2.0 only: with --vda-version 2.1.0 the headers say
 *     2.1.0 and the library's 2.0 validation is applied to the 2.1 messages it receives.
 */
"use strict";

const { AgvController, VirtualAgvAdapter, ActionStatus, Topic } = require("vda-5050-lib");

function parseArgs(argv) {
    const opts = {
        serial: undefined,
        manufacturer: "vdalib",
        broker: "mqtt://127.0.0.1:1883",
        interface: "uagv",
        vdaVersion: "2.0.0",
        mapId: "local",
        x: 0,
        y: 0,
        theta: 0,
        lastNode: "",
        speed: 5,
        actionSeconds: 0.1,
        stateIntervalMs: 300,
        tickRate: 20,
        deviationDefault: 0.01,
        arriveOffset: 0,
        rejectOrders: false,
        noLoadActions: false,
        keepValidationError: false,
        acceptDelayMs: 0,
        lateSubscribeMs: 0,
        offlineMs: 2000,
        series: "vda-5050-lib virtual vehicle",
    };
    const flags = {
        "--reject-orders": "rejectOrders",
        "--keep-validation-error": "keepValidationError",
        "--no-load-actions": "noLoadActions",
    };
    const numbers = new Set(["x", "y", "theta", "speed", "actionSeconds", "stateIntervalMs", "tickRate",
        "deviationDefault", "arriveOffset", "acceptDelayMs", "lateSubscribeMs", "offlineMs"]);
    for (let i = 0; i < argv.length; i++) {
        const arg = argv[i];
        if (flags[arg]) {
            opts[flags[arg]] = true;
            continue;
        }
        if (!arg.startsWith("--") || i + 1 >= argv.length) {
            fail(`unknown or incomplete option ${arg}`);
        }
        const key = arg.slice(2).replace(/-([a-z])/g, (_, c) => c.toUpperCase());
        if (!(key in opts)) {
            fail(`unknown option ${arg}`);
        }
        const value = argv[++i];
        opts[key] = numbers.has(key) ? Number(value) : value;
        if (numbers.has(key) && !Number.isFinite(opts[key])) {
            fail(`${arg} needs a number, got ${value}`);
        }
    }
    if (!opts.serial) {
        fail("--serial is required");
    }
    if (!/^2\.[01]\.\d+$/.test(opts.vdaVersion)) {
        fail(`--vda-version must be 2.0.x or 2.1.x, got ${opts.vdaVersion}`);
    }
    return opts;
}

function fail(message) {
    process.stderr.write(`vehicle.js: ${message}\n`);
    process.exit(2);
}

function log(event, fields = {}) {
    process.stdout.write(JSON.stringify({ t: new Date().toISOString(), event, ...fields }) + "\n");
}

const OPTS = parseArgs(process.argv.slice(2));
// the library's own protocol version (validators, factsheetRequest); the headers say OPTS.vdaVersion
const LIB_VERSION = "2.0.0";

const STALE_ERROR = {
    errorType: "validationError",
    errorLevel: "WARNING",
    errorDescription: "invalid order: an order received before this run (kept as an old error)",
    errorReferences: [{ referenceKey: "topic", referenceValue: "order" }],
};

function factsheet() {
    return {
        typeSpecification: {
            seriesName: OPTS.series,
            seriesDescription: "vda-5050-lib VirtualAgvAdapter, fleetbid conformance tests",
            agvKinematic: "OMNI",
            agvClass: "CARRIER",
            maxLoadMass: 500,
            localizationTypes: ["NATURAL"],
            navigationTypes: ["AUTONOMOUS"],
        },
        physicalParameters: {
            speedMin: 0.01,
            speedMax: OPTS.speed,
            accelerationMax: 10,
            decelerationMax: 10,
            heightMin: 0.3,
            heightMax: 0.5,
            width: 0.8,
            length: 1.2,
        },
        protocolLimits: {
            maxStringLens: {},
            maxArrayLens: {},
            timing: { minOrderInterval: 0.1, minStateInterval: 0.1 },
        },
        protocolFeatures: {
            optionalParameters: [],
            agvActions: [
                ...(OPTS.noLoadActions ? [] : loadActions),
                { actionType: "startPause", actionScopes: ["INSTANT"] },
                { actionType: "stopPause", actionScopes: ["INSTANT"] },
                { actionType: "cancelOrder", actionScopes: ["INSTANT"] },
                { actionType: "stateRequest", actionScopes: ["INSTANT"] },
                { actionType: "factsheetRequest", actionScopes: ["INSTANT"] },
            ],
        },
        agvGeometry: {},
        loadSpecification: { loadPositions: ["front"] },
    };
}

const loadActions = [
    {
        actionType: "pick",
        actionScopes: ["NODE"],
        actionParameters: [{ key: "loadId", valueDataType: "STRING", isOptional: true }],
    },
    {
        actionType: "drop",
        actionScopes: ["NODE"],
        actionParameters: [{ key: "loadId", valueDataType: "STRING", isOptional: true }],
    },
];

class ConformanceAdapter extends VirtualAgvAdapter {
    get name() {
        return "ConformanceAdapter";
    }

    attach(context) {
        super.attach(context);
        this.controller.updateFactsheet(factsheet());
    }

    get actionDefinitions() {
        const seconds = OPTS.actionSeconds;
        const loadAction = (actionType, linkedState) => ({
            actionType,
            actionScopes: "node",
            actionParameterConstraints: {
                loadId: value => value === undefined || typeof value === "string",
            },
            transitions: {
                ON_INIT: { next: ActionStatus.Running },
                ON_CANCEL: {},
                [ActionStatus.Running]: { durationTime: seconds, next: ActionStatus.Finished },
                [ActionStatus.Finished]: {
                    resultDescription: () => `${actionType} finished`,
                    linkedState,
                },
                [ActionStatus.Failed]: { errorDescription: () => `${actionType} failed` },
            },
        });
        const loadOf = context => {
            const p = (context.action.actionParameters || []).find(q => q.key === "loadId");
            return p ? String(p.value) : "unknown";
        };
        const others = super.actionDefinitions.filter(d => d.actionType !== "pick" && d.actionType !== "drop");
        if (OPTS.noLoadActions) {
            return others; // pick and drop: "not supported", the order is rejected
        }
        return others
            .concat([
                loadAction("pick", context => {
                    this._vehicleState.currentLoad = { loadId: loadOf(context), loadType: "EPAL" };
                    log("picked", { loadId: loadOf(context) });
                    return { loads: [this._vehicleState.currentLoad] };
                }),
                loadAction("drop", context => {
                    this._vehicleState.currentLoad = undefined;
                    log("dropped", { loadId: loadOf(context) });
                    return { loads: [] };
                }),
            ]);
    }

    isNodeWithinDeviationRange(node) {
        const p = node.nodePosition;
        if (!p) {
            return [];
        }
        const pos = this._vehicleState.position;
        const refs = [];
        if (p.mapId !== pos.mapId) {
            refs.push({ referenceKey: "nodePosition.mapId", referenceValue: String(pos.mapId) });
        }
        const allowed = typeof p.allowedDeviationXY === "number" ? p.allowedDeviationXY : OPTS.deviationDefault;
        const dist = Math.hypot(pos.x - p.x, pos.y - p.y);
        if (dist > allowed + 1e-9) {
            refs.push({ referenceKey: "nodePosition.allowedDeviationXY", referenceValue: String(allowed) });
            log("node out of deviation range", { nodeId: node.nodeId, distance: dist, allowed });
        }
        return refs;
    }

    isRouteTraversable(context) {
        if (OPTS.rejectOrders) {
            return [{ referenceKey: AgvController.REF_KEY_ERROR_DESCRIPTION_DETAIL, referenceValue: "this vehicle rejects every order" }];
        }
        return super.isRouteTraversable(context);
    }

    traverseEdge(context) {
        if (OPTS.arriveOffset) {
            const arrived = context.edgeTraversed;
            context = {
                ...context,
                edgeTraversed: () => {
                    this._vehicleState.position.x += OPTS.arriveOffset;
                    const { lastNodeId: _, ...position } = this._vehicleState.position;
                    this.controller.updateAgvPositionVelocity(position);
                    arrived();
                },
            };
        }
        super.traverseEdge(context);
    }

    reboot() {
        this._traverseContext = undefined;
        this._actionStateMachines = [];
        this._vehicleState.isPaused = false;
        if (this._vehicleState.isDriving) {
            this.stopDriving(false);
        }
    }
}

class ConformanceController extends AgvController {
    getProtocolVersion() {
        return OPTS.vdaVersion;
    }

    validateTopicObject(topic, object, vdaVersion) {
        if (OPTS.vdaVersion !== LIB_VERSION && object && typeof object.version === "string" && /^2\./.test(object.version)) {
            object = { ...object, version: LIB_VERSION };
        }
        return super.validateTopicObject(topic, object, LIB_VERSION);
    }

    _getNodeStates(order, excludeFirstNode = false) {
        const states = super._getNodeStates(order, excludeFirstNode);
        if (/^2\.1\./.test(OPTS.vdaVersion)) {
            // a 2.1 nodeState's nodePosition has x, y, theta and mapId only
            for (const s of states) {
                if (s.nodePosition) {
                    const { x, y, theta, mapId } = s.nodePosition;
                    s.nodePosition = theta === undefined ? { x, y, mapId } : { x, y, theta, mapId };
                }
            }
        }
        return states;
    }

    _processOrder(order) {
        log("order", { orderId: order && order.orderId, orderUpdateId: order && order.orderUpdateId });
        if (OPTS.acceptDelayMs > 0) {
            setTimeout(() => super._processOrder(order), OPTS.acceptDelayMs);
        } else {
            super._processOrder(order);
        }
    }

    _processInstantActions(actions) {
        log("instantActions", { types: ((actions && actions.actions) || []).map(a => a.actionType) });
        // VDA 5050 2.x names the list `actions`; the library reads `instantActions` (1.1)
        if (actions && Array.isArray(actions.actions) && actions.instantActions === undefined) {
            actions = { ...actions, instantActions: actions.actions };
        }
        super._processInstantActions(actions);
    }

    async _subscribeOnStarted() {
        if (OPTS.lateSubscribeMs > 0) {
            await new Promise(resolve => setTimeout(resolve, OPTS.lateSubscribeMs));
        }
        await super._subscribeOnStarted();
        log("subscribed");
    }

    _getNonOrderRejectionErrors(keepOrderActionErrors) {
        const errors = super._getNonOrderRejectionErrors(keepOrderActionErrors);
        if (OPTS.keepValidationError && !errors.some(e => e.errorDescription === STALE_ERROR.errorDescription)) {
            errors.push({ ...STALE_ERROR });
        }
        return errors;
    }

    _emitConnectionStateChange(state) {
        const previous = this._connectionState;
        if (state === "online" && previous !== "online" && this._wasOnline) {
            // back after a broken connection: the retained message is still the last will
            this.publish(Topic.Connection, { connectionState: "ONLINE" }, { retainMessage: true })
                .then(() => log("online again"))
                .catch(err => log("cannot announce ONLINE", { error: String(err) }));
        }
        if (state === "online") {
            this._wasOnline = true;
        }
        super._emitConnectionStateChange(state);
    }

    dropNetwork(ms) {
        const mqtt = this._mqtt;
        if (!mqtt || !mqtt.connected) {
            return;
        }
        log("network down", { ms });
        mqtt.options.reconnectPeriod = ms;
        mqtt.once("connect", () => {
            mqtt.options.reconnectPeriod = 1000;
        });
        mqtt.stream.destroy();
    }

    reboot() {
        log("reboot", { orderId: this._currentState.orderId });
        this._agvAdapter.reboot();
        this.currentOrder = undefined;
        this._cancelOrderContext = undefined;
        this._currentPausedNode = undefined;
        this._currentInstantActions = [];
        this._instantActionsEndedPublishCount.clear();
        this._instantActionsErroredPublishCount.clear();
        this._updateState({
            orderId: "",
            orderUpdateId: 0,
            lastNodeSequenceId: 0,
            nodeStates: [],
            edgeStates: [],
            actionStates: [],
            errors: OPTS.keepValidationError ? [{ ...STALE_ERROR }] : [],
            driving: false,
            paused: false,
        }, true);
    }
}

async function main() {
    const agvId = { manufacturer: OPTS.manufacturer, serialNumber: OPTS.serial };
    const clientOptions = {
        interfaceName: OPTS.interface,
        transport: { brokerUrl: OPTS.broker, heartbeat: 5, reconnectPeriod: 1000, connectTimeout: 5000 },
        vdaVersion: LIB_VERSION,
    };
    const controllerOptions = {
        agvAdapterType: ConformanceAdapter,
        publishStateInterval: OPTS.stateIntervalMs,
        publishVisualizationInterval: 1000,
        finalInstantActionStateChangePublishCount: 3,
    };
    const adapterOptions = {
        initialPosition: { mapId: OPTS.mapId, x: OPTS.x, y: OPTS.y, theta: OPTS.theta, lastNodeId: OPTS.lastNode },
        vehicleSpeed: OPTS.speed,
        tickRate: OPTS.tickRate,
        agvNormalDeviationXyTolerance: OPTS.deviationDefault,
    };
    const controller = new ConformanceController(agvId, clientOptions, controllerOptions, adapterOptions);
    if (OPTS.keepValidationError) {
        controller.updateErrors({ ...STALE_ERROR }, "add", false);
    }
    let stopping = false;
    const stop = async () => {
        if (stopping) {
            return;
        }
        stopping = true;
        log("stopping");
        const timer = setTimeout(() => process.exit(1), 3000);
        try {
            await controller.stop();
        } finally {
            clearTimeout(timer);
            process.exit(0);
        }
    };
    process.on("SIGTERM", stop);
    process.on("SIGINT", stop);
    process.on("SIGUSR1", () => controller.dropNetwork(OPTS.offlineMs));
    process.on("SIGUSR2", () => controller.reboot());
    await controller.start();
    log("ready", { serial: OPTS.serial, version: OPTS.vdaVersion });
}

main().catch(err => {
    process.stderr.write(`vehicle.js: ${err && err.stack ? err.stack : err}\n`);
    process.exit(1);
});
