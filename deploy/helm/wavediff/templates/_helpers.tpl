{{/* Names, labels and the Redis wiring shared by the API, the workers and the autoscalers. */}}

{{- define "wavediff.fullname" -}}
{{- if contains .Chart.Name .Release.Name -}}
{{- .Release.Name | trunc 50 | trimSuffix "-" -}}
{{- else -}}
{{- printf "%s-%s" .Release.Name .Chart.Name | trunc 50 | trimSuffix "-" -}}
{{- end -}}
{{- end -}}

{{- define "wavediff.labels" -}}
app.kubernetes.io/name: {{ .Chart.Name }}
app.kubernetes.io/instance: {{ .Release.Name }}
{{ include "wavediff.metaLabels" . }}
{{- end -}}

{{/* The labels besides a selector's (which has name and instance): put beside wavediff.selector. */}}
{{- define "wavediff.metaLabels" -}}
app.kubernetes.io/version: {{ .Chart.AppVersion | quote }}
app.kubernetes.io/managed-by: {{ .Release.Service }}
helm.sh/chart: {{ printf "%s-%s" .Chart.Name .Chart.Version }}
{{- end -}}

{{/* Selector labels of one component; ctx: dict "root" $ "component" "api|worker|redis" ["model" NAME]. */}}
{{- define "wavediff.selector" -}}
app.kubernetes.io/name: {{ .root.Chart.Name }}
app.kubernetes.io/instance: {{ .root.Release.Name }}
app.kubernetes.io/component: {{ .component }}
{{- if .model }}
wavediff.io/model: {{ .model }}
{{- end }}
{{- end -}}

{{/* A model's worker settings: worker's defaults, each key the model sets replacing the default (0 and false
     included, which Helm's `default` and mergeOverwrite would drop). Returns YAML; use with fromYaml. */}}
{{- define "wavediff.workerConfig" -}}
{{- $out := deepCopy .root.Values.worker -}}
{{- range $k, $v := .model }}{{ $_ := set $out $k $v }}{{ end -}}
{{- if not (hasKey $out "model") }}{{ $_ := set $out "model" .model.name }}{{ end -}}
{{- toYaml $out -}}
{{- end -}}

{{- define "wavediff.workerName" -}}
{{- printf "%s-worker-%s" (include "wavediff.fullname" .root) (.name | lower | replace "_" "-" | replace "." "-") | trunc 63 | trimSuffix "-" -}}
{{- end -}}

{{- define "wavediff.redisSecretName" -}}
{{- .Values.redis.auth.existingSecret | default (printf "%s-redis" (include "wavediff.fullname" .)) -}}
{{- end -}}

{{- define "wavediff.redisAuth" -}}
{{- if or .Values.redis.auth.existingSecret .Values.redis.auth.password }}true{{ end -}}
{{- end -}}

{{- define "wavediff.redisUrl" -}}
{{- if eq .Values.redis.mode "internal" -}}
redis://{{ include "wavediff.fullname" . }}-redis:6379/0
{{- else if eq .Values.redis.mode "external" -}}
{{- required "redis.url is required with redis.mode external (e.g. rediss://HOST:6380/0)" .Values.redis.url -}}
{{- else -}}
{{- fail (printf "redis.mode must be internal or external, not %q" .Values.redis.mode) -}}
{{- end -}}
{{- end -}}

{{/* host:port for KEDA, whose operator runs in another namespace: the in-cluster name is fully qualified. */}}
{{- define "wavediff.redisAddress" -}}
{{- if eq .Values.redis.mode "internal" -}}
{{ include "wavediff.fullname" . }}-redis.{{ .Release.Namespace }}.svc.cluster.local:6379
{{- else -}}
{{- $u := urlParse (include "wavediff.redisUrl" .) -}}
{{- if not (contains ":" $u.host) }}{{ fail "redis.url must name its port, e.g. rediss://HOST:6380/0" }}{{ end -}}
{{- $u.host -}}
{{- end -}}
{{- end -}}

{{- define "wavediff.redisDatabase" -}}
{{- (urlParse (include "wavediff.redisUrl" .)).path | trimPrefix "/" | default "0" -}}
{{- end -}}

{{- define "wavediff.redisTLS" -}}
{{- if eq (urlParse (include "wavediff.redisUrl" .)).scheme "rediss" }}true{{ end -}}
{{- end -}}

{{/* The environment that points a process at Redis: the URL, the credentials from their Secret, the CA. */}}
{{- define "wavediff.redisEnv" -}}
- name: WAVEDIFF_REDIS_URL
  value: {{ include "wavediff.redisUrl" . | quote }}
- name: WAVEDIFF_NAMESPACE
  value: {{ .Values.queueNamespace | quote }}
{{- if .Values.redis.username }}
- name: WAVEDIFF_REDIS_USERNAME
  value: {{ .Values.redis.username | quote }}
{{- end }}
{{- if include "wavediff.redisAuth" . }}
- name: WAVEDIFF_REDIS_PASSWORD
  valueFrom:
    secretKeyRef:
      name: {{ include "wavediff.redisSecretName" . }}
      key: {{ .Values.redis.auth.passwordKey }}
{{- end }}
{{- if .Values.redis.tls.caSecret }}
- name: WAVEDIFF_REDIS_CA
  value: /etc/wavediff/redis-ca/{{ .Values.redis.tls.caKey }}
{{- end }}
{{- end -}}

{{- define "wavediff.redisCaVolume" -}}
{{- if .Values.redis.tls.caSecret }}
- name: redis-ca
  secret:
    secretName: {{ .Values.redis.tls.caSecret }}
{{- end }}
{{- end -}}

{{- define "wavediff.redisCaMount" -}}
{{- if .Values.redis.tls.caSecret }}
- name: redis-ca
  mountPath: /etc/wavediff/redis-ca
  readOnly: true
{{- end }}
{{- end -}}

{{- define "wavediff.podSecurity" -}}
runAsNonRoot: true
runAsUser: 10001
runAsGroup: 10001
fsGroup: 10001
seccompProfile:
  type: RuntimeDefault
{{- end -}}

{{- define "wavediff.containerSecurity" -}}
allowPrivilegeEscalation: false
readOnlyRootFilesystem: true
capabilities:
  drop: ["ALL"]
{{- end -}}

{{- define "wavediff.autoscalingMode" -}}
{{- $m := .Values.autoscaling.mode -}}
{{- if not (has $m (list "keda" "hpa" "none")) -}}
{{- fail (printf "autoscaling.mode must be keda, hpa or none, not %q" $m) -}}
{{- end -}}
{{- $m -}}
{{- end -}}
